//! The algorithms' tables: each one's hyperparameters with documented
//! defaults and the checks of its own fields. The algorithms themselves are
//! in the server (server/src/algo/), one file each under the same name.

pub mod a2c;
pub mod airl;
pub mod bc;
pub mod dac;
pub mod dynamics;
pub mod gail;
pub mod gcl;
pub mod iq_learn;
pub mod maxent;
pub mod ppo;
pub mod reinforce;
pub mod reward;
pub mod sac;
pub mod sqil;
pub mod trpo;
