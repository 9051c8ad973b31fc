//! The jobs that learn a policy by acting in an environment: RL on the
//! environment's reward, GAIL, AIRL and GCL on a learned one, and BC; and
//! the off-policy ones (SAC over a replay buffer fed by actor tasks).

use std::sync::Arc;

use irl_core::Env;
use irl_core::demos::Demos;
use irl_core::dynamics::DynamicsModel;
use serde::{Deserialize, Serialize};

use crate::algo::gcl::ImportanceWeights;
use crate::tables::{DemosConfig, EnvSpec, EvalConfig, PolicyConfig, RolloutConfig, TrainConfig};
use crate::{
    A2cConfig, AirlConfig, AlgoKind, BcConfig, DacConfig, GailConfig, GclConfig, IqLearnConfig, PpoConfig, ReinforceConfig, ReplayConfig,
    RewardFrom, SacConfig, SpecError, SqilConfig, TrpoConfig,
};

/// A policy-learning job: where it acts, how it is scored, its networks, and
/// how it learns.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySpec {
    /// `[env]`: the environment the policy is trained in.
    pub env: EnvSpec,
    /// `[rollout]`: how experience is gathered (off-policy jobs: how many
    /// environments the actors step, in stretches of `steps_per_env`).
    pub rollout: RolloutConfig,
    /// `[eval]`: how, and in which environment, the policy is scored on the
    /// true reward.
    pub eval: EvalConfig,
    /// `[policy]`: the policy and value networks.
    pub policy: PolicyConfig,
    /// `[learner]`: the device the server trains them on.
    pub learner: crate::LearnerConfig,
    /// The demonstrations: required by BC and the learned rewards, and by a
    /// BC warm start.
    pub demos: Option<DemosConfig>,
    /// How the job learns, as `algo` and `optimizer` choose, with that
    /// method's tables.
    pub method: Method,
}

/// How a policy job learns.
#[derive(Clone, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // one per job: boxing would only add noise
pub enum Method {
    /// Behavioural cloning of the demonstrations; no training rollouts.
    Bc(BcConfig),
    /// Iterations of rollouts and policy-optimizer steps.
    Online(Online),
    /// Actors stream transitions into a replay buffer; SAC updates from it
    /// as they arrive (`optimizer = "sac"`).
    OffPolicy(OffPolicy),
}

/// An off-policy job: its stopping rules (an iteration is
/// `rollout.num_envs x rollout.steps_per_env` env steps received), SAC, its
/// replay buffer, and the reward SAC maximizes.
#[derive(Clone, Debug, PartialEq)]
pub struct OffPolicy {
    /// `[train]`: the stopping rules and checkpoints.
    pub train: TrainConfig,
    /// `[sac]`: the actor-critic update.
    pub sac: SacConfig,
    /// `[replay]`: the replay buffer and its log on disk.
    pub replay: ReplayConfig,
    /// What SAC maximizes, set by `algo`, with its table.
    pub reward: OffPolicyReward,
}

impl OffPolicy {
    /// Whether actor tasks step environments for it: all but offline
    /// IQ-Learn, which learns from the demonstrations alone.
    pub fn runs_actors(&self) -> bool {
        !matches!(&self.reward, OffPolicyReward::IqLearn(iq) if iq.mode == crate::IqMode::Offline)
    }
}

/// The reward of an off-policy job.
#[derive(Clone, Debug, PartialEq)]
pub enum OffPolicyReward {
    /// The environment's own (`algo = "rl"`, `optimizer = "sac"`).
    Env,
    /// Another job's learned reward (`algo = "rl"` with `[reward]`).
    Transferred(RewardFrom),
    /// 1 on the demonstrations' steps, 0 on the replay's (`algo = "sqil"`).
    Sqil(SqilConfig),
    /// A discriminator's logit (`algo = "dac"`).
    Dac(DacConfig),
    /// No reward: IQ-Learn's critic loss takes the TD loss's place
    /// (`algo = "iq_learn"`).
    IqLearn(IqLearnConfig),
}

/// A job that trains by rollouts: its stopping rules, its policy optimizer,
/// the reward that optimizer maximizes, and an optional BC warm start.
#[derive(Clone, Debug, PartialEq)]
pub struct Online {
    /// `[train]`: the stopping rules and checkpoints.
    pub train: TrainConfig,
    /// The policy optimizer with its table (`optimizer`, default ppo).
    pub optimizer: Optimizer,
    /// The reward the optimizer maximizes, set by `algo`, with its table.
    pub reward: Reward,
    /// Clone the demonstrations before the first iteration (`[bc]` with
    /// `warm_start = true`).
    pub warm_start: Option<BcConfig>,
}

/// The reward the policy optimizer maximizes.
#[derive(Clone, Debug, PartialEq)]
pub enum Reward {
    /// The environment's own (`algo = "rl"`).
    Env,
    /// Another job's learned reward, fixed (`algo = "rl"` with `[reward]`).
    Transferred(RewardFrom),
    /// A GAIL discriminator's, `-log(1 - D)` or `log D` (`algo = "gail"`).
    Gail(GailConfig),
    /// AIRL's f(s, a, s') - log π(a|s), whose g is the recovered reward
    /// (`algo = "airl"`).
    Airl(AirlConfig),
    /// GCL's -c(s, a) - α log π(a|s), α its `entropy_weight` (`algo = "gcl"`).
    Gcl(GclConfig),
}

/// The policy optimizer and its table (`optimizer = "..."`, default PPO).
#[derive(Clone, Debug, PartialEq)]
pub enum Optimizer {
    /// PPO, `[ppo]` (the default).
    Ppo(PpoConfig),
    /// TRPO, `[trpo]`.
    Trpo(TrpoConfig),
    /// Synchronous advantage actor-critic, `[a2c]`.
    A2c(A2cConfig),
    /// REINFORCE with a learned baseline, `[reinforce]`.
    Reinforce(ReinforceConfig),
}

/// The names of the policy optimizers, as `optimizer = "..."` spells them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    /// `reinforce`: REINFORCE with a learned baseline.
    Reinforce,
    /// `a2c`: synchronous advantage actor-critic.
    A2c,
    /// `ppo`: proximal policy optimization, the default.
    #[default]
    Ppo,
    /// `trpo`: trust region policy optimization.
    Trpo,
}

impl OptimizerKind {
    /// Every on-policy optimizer, whose tables a job of another optimizer must
    /// not hold (SAC, the off-policy jobs' `optimizer = "sac"`, is not one).
    pub const ALL: [OptimizerKind; 4] = [Self::Ppo, Self::Trpo, Self::A2c, Self::Reinforce];

    /// Its name, which is also the name of its table.
    pub fn name(self) -> &'static str {
        match self {
            Self::Reinforce => "reinforce",
            Self::A2c => "a2c",
            Self::Ppo => "ppo",
            Self::Trpo => "trpo",
        }
    }
}

impl Optimizer {
    /// Which optimizer this is, without its table.
    pub fn kind(&self) -> OptimizerKind {
        match self {
            Self::Ppo(_) => OptimizerKind::Ppo,
            Self::Trpo(_) => OptimizerKind::Trpo,
            Self::A2c(_) => OptimizerKind::A2c,
            Self::Reinforce(_) => OptimizerKind::Reinforce,
        }
    }

    /// Its discount factor γ.
    pub fn gamma(&self) -> f64 {
        match self {
            Self::Ppo(c) => c.gamma,
            Self::Trpo(c) => c.gamma,
            Self::A2c(c) => c.gamma,
            Self::Reinforce(c) => c.gamma,
        }
    }

    /// Checks the optimizer's table; the error names the first field out of
    /// range (`ppo.learning_rate`).
    pub fn validate(&self) -> Result<(), SpecError> {
        match self {
            Self::Ppo(c) => c.validate(),
            Self::Trpo(c) => c.validate(),
            Self::A2c(c) => c.validate(),
            Self::Reinforce(c) => c.validate(),
        }
    }
}

impl Default for Optimizer {
    fn default() -> Self {
        Self::Ppo(PpoConfig::default())
    }
}

impl Reward {
    fn algo(&self) -> AlgoKind {
        match self {
            Self::Env | Self::Transferred(_) => AlgoKind::Rl,
            Self::Gail(_) => AlgoKind::Gail,
            Self::Airl(_) => AlgoKind::Airl,
            Self::Gcl(_) => AlgoKind::Gcl,
        }
    }

    /// The reward of `algo` with its default table.
    fn default_of(algo: AlgoKind) -> Option<Self> {
        Some(match algo {
            AlgoKind::Rl => Self::Env,
            AlgoKind::Gail => Self::Gail(GailConfig::default()),
            AlgoKind::Airl => Self::Airl(AirlConfig::default()),
            AlgoKind::Gcl => Self::Gcl(GclConfig::default()),
            _ => return None,
        })
    }
}

impl PolicySpec {
    /// Fills in what the file left to the environment: GAIL's reward and
    /// SQIL's absorbing state follow how the episodes end
    /// ([`GailConfig::default_reward`], [`SqilConfig::default_absorbing`]).
    pub(crate) fn resolve(&mut self) {
        let termination = self.env.termination();
        match &mut self.method {
            Method::Online(Online { reward: Reward::Gail(gail), .. }) => {
                gail.reward.get_or_insert(GailConfig::default_reward(termination));
            }
            Method::OffPolicy(OffPolicy { reward: OffPolicyReward::Sqil(sqil), .. }) => {
                sqil.absorbing.get_or_insert(SqilConfig::default_absorbing(termination));
            }
            _ => {}
        }
    }

    /// What looks wrong in the job though it runs (each names its field):
    /// `irl check`, `irl submit` and `irl run` print them, and the server
    /// logs them at submit.
    pub fn warnings(&self) -> Vec<String> {
        let mut warnings = Vec::new();
        match &self.method {
            Method::Online(Online { reward: Reward::Gail(gail), .. }) => {
                warnings.extend(gail.sign_warning(&self.env.id, self.env.termination()));
            }
            Method::OffPolicy(OffPolicy { reward: OffPolicyReward::Sqil(sqil), .. }) => {
                warnings.extend(sqil.absorbing_warning(&self.env.id, self.env.termination()));
            }
            _ => {}
        }
        // A transferred GAIL reward's function of D, as `[gail] reward`'s.
        if let Some(kind) = self.transferred_reward().and_then(|from| from.gail_reward) {
            let gail = crate::GailConfig { reward: Some(kind), ..Default::default() };
            let warning = gail.sign_warning(&self.env.id, self.env.termination());
            warnings.extend(warning.map(|w| w.replacen("gail.reward", "reward.gail_reward", 1)));
        }
        warnings
    }

    /// The job's algorithm, as its method and reward say (RL for the
    /// environment's reward, on- or off-policy).
    pub fn algo(&self) -> AlgoKind {
        match &self.method {
            Method::Bc(_) => AlgoKind::Bc,
            Method::Online(o) => o.reward.algo(),
            Method::OffPolicy(o) => match o.reward {
                OffPolicyReward::Env | OffPolicyReward::Transferred(_) => AlgoKind::Rl,
                OffPolicyReward::Sqil(_) => AlgoKind::Sqil,
                OffPolicyReward::Dac(_) => AlgoKind::Dac,
                OffPolicyReward::IqLearn(_) => AlgoKind::IqLearn,
            },
        }
    }

    /// `[reward]`: the other job's reward this `algo = "rl"` job trains on.
    pub fn transferred_reward(&self) -> Option<&RewardFrom> {
        match &self.method {
            Method::Online(Online { reward: Reward::Transferred(from), .. }) => Some(from),
            Method::OffPolicy(OffPolicy { reward: OffPolicyReward::Transferred(from), .. }) => Some(from),
            _ => None,
        }
    }

    /// Whether the job learns a reward (and writes reward.safetensors):
    /// GAIL, AIRL, GCL, DAC and IQ-Learn.
    pub fn learns_reward(&self) -> bool {
        match &self.method {
            Method::Bc(_) => false,
            Method::Online(o) => !matches!(o.reward, Reward::Env | Reward::Transferred(_)),
            Method::OffPolicy(o) => matches!(o.reward, OffPolicyReward::Dac(_) | OffPolicyReward::IqLearn(_)),
        }
    }

    /// The off-policy part, for the jobs that have one.
    pub fn off_policy(&self) -> Option<&OffPolicy> {
        match &self.method {
            Method::OffPolicy(o) => Some(o),
            _ => None,
        }
    }

    /// The stopping rules, for every job but BC.
    pub fn train(&self) -> Option<&TrainConfig> {
        match &self.method {
            Method::Online(o) => Some(&o.train),
            Method::OffPolicy(o) => Some(&o.train),
            Method::Bc(_) => None,
        }
    }

    /// The on-policy rollout-training part: None for BC and for the
    /// off-policy jobs (`optimizer = "sac"`: [`PolicySpec::off_policy`]).
    pub fn online(&self) -> Option<&Online> {
        match &self.method {
            Method::Online(o) => Some(o),
            _ => None,
        }
    }

    /// The BC settings that clone the demos first: the whole of a BC job, or
    /// another job's warm start.
    pub fn cloning(&self) -> Option<&BcConfig> {
        match &self.method {
            Method::Bc(bc) => Some(bc),
            Method::Online(o) => o.warm_start.as_ref(),
            Method::OffPolicy(_) => None,
        }
    }

    /// γ of the policy optimizer (0.99 for BC, which has none: the
    /// discount the learned-reward measures use).
    pub fn discount(&self) -> f64 {
        match &self.method {
            Method::Online(o) => o.optimizer.gamma(),
            Method::OffPolicy(o) => o.sac.gamma,
            Method::Bc(_) => 0.99,
        }
    }

    /// The environment evaluations run in: `[eval.env]`, else the training one.
    pub fn eval_env(&self) -> &EnvSpec {
        self.eval.env.as_ref().unwrap_or(&self.env)
    }

    /// The same job with another policy-learning algorithm (`irl study
    /// --algo`): the environment, rollouts, evaluation, networks,
    /// demonstrations, stopping rules and optimizer stay; the new
    /// algorithm's table starts from its defaults.
    pub fn with_algo(&self, algo: AlgoKind) -> Result<Self, SpecError> {
        let mut spec = self.clone();
        if algo == self.algo() {
            return Ok(spec);
        }
        spec.method = match (algo, &self.method) {
            (AlgoKind::Bc, Method::Bc(bc)) => Method::Bc(bc.clone()),
            (AlgoKind::Bc, Method::Online(o)) => Method::Bc(o.warm_start.clone().unwrap_or_default()),
            (_, Method::OffPolicy(_)) => {
                return Err(SpecError::new("algo", "an off-policy job's algorithm cannot be swapped for another (irl study --algo)"));
            }
            (_, method) => {
                let reward =
                    Reward::default_of(algo).ok_or_else(|| SpecError::new("algo", format!("'{}' does not learn a policy", algo.name())))?;
                match method {
                    Method::Online(o) => Method::Online(Online { reward, ..o.clone() }),
                    Method::OffPolicy(_) => unreachable!("refused above"),
                    Method::Bc(_) => {
                        Method::Online(Online { train: TrainConfig::default(), optimizer: Optimizer::default(), reward, warm_start: None })
                    }
                }
            }
        };
        if let Method::Online(Online { reward: Reward::Airl(airl), optimizer, .. }) = &mut spec.method {
            airl.gamma = Some(airl.discount(optimizer.gamma()));
        }
        spec.validate()?;
        Ok(spec)
    }

    /// Checks every table and the rules between them.
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.env.id.is_empty() {
            return Err(SpecError::new(
                "env.id",
                "missing: every job but a dynamics fit acts in an environment ([env] id = \"CartPole-v1\")",
            ));
        }
        self.rollout.validate()?;
        self.eval.validate()?;
        self.policy.validate()?;
        if let Some(demos) = &self.demos {
            demos.validate()?;
        }
        self.validate_method()?;
        self.validate_envs()
    }

    fn validate_method(&self) -> Result<(), SpecError> {
        let algo = self.algo();
        if algo.needs_demos() && self.demos.is_none() {
            return Err(SpecError::new(
                "demos",
                format!("algorithm '{}' learns from demonstrations: add a [demos] table with a path", algo.name()),
            ));
        }
        let online = match &self.method {
            Method::Bc(bc) => return bc.validate(),
            Method::OffPolicy(off) => return self.validate_off_policy(off),
            Method::Online(online) => online,
        };
        online.train.validate()?;
        online.optimizer.validate()?;
        if let Some(bc) = &online.warm_start {
            bc.validate()?;
            if self.demos.is_none() {
                return Err(SpecError::new("bc.warm_start", "cloning needs demonstrations: add a [demos] table with a path"));
            }
        }
        match &online.reward {
            Reward::Env => Ok(()),
            Reward::Transferred(from) => from.validate(),
            Reward::Gail(gail) => gail.validate(),
            Reward::Airl(airl) => {
                airl.validate()?;
                let (theirs, ours) = (online.optimizer.gamma(), airl.discount(online.optimizer.gamma()));
                if theirs != ours {
                    let opt = online.optimizer.kind().name();
                    return Err(SpecError::new(
                        "airl.gamma",
                        format!(
                            "{ours} differs from {opt}.gamma = {theirs}: the shaping term cancels only with the optimizer's γ; remove airl.gamma"
                        ),
                    ));
                }
                Ok(())
            }
            Reward::Gcl(gcl) => {
                gcl.validate()?;
                if gcl.importance == ImportanceWeights::Trajectory && self.rollout.episodes_per_env.is_none() {
                    return Err(SpecError::new("gcl.importance", "trajectory weights need whole episodes: set rollout.episodes_per_env"));
                }
                Ok(())
            }
        }
    }

    fn validate_off_policy(&self, off: &OffPolicy) -> Result<(), SpecError> {
        off.train.validate()?;
        off.sac.validate()?;
        off.replay.validate()?;
        match &off.reward {
            OffPolicyReward::Sqil(sqil) => sqil.validate()?,
            OffPolicyReward::Dac(dac) => dac.validate()?,
            OffPolicyReward::IqLearn(iq) => iq.validate()?,
            OffPolicyReward::Transferred(from) => {
                from.validate()?;
                if from.entropy_bonus != 0.0 {
                    return Err(SpecError::new(
                        "reward.entropy_bonus",
                        "SAC's objective has its entropy term already (sac.alpha): entropy_bonus is for on-policy optimizers",
                    ));
                }
            }
            OffPolicyReward::Env => {}
        }
        if self.rollout.episodes_per_env.is_some() {
            return Err(SpecError::new(
                "rollout.episodes_per_env",
                "actors step until the job ends, in stretches of rollout.steps_per_env: remove episodes_per_env",
            ));
        }
        Ok(())
    }

    /// Builds the training and evaluation environments (a `learned:` one
    /// only once its model is uploaded: [`PolicySpec::check_model`]).
    fn validate_envs(&self) -> Result<(), SpecError> {
        let train_env = if self.env.is_learned() { None } else { Some(self.env.make("env", None)?) };
        let eval_env = self.eval.env.as_ref().map(|e| e.make("eval.env", None)).transpose()?;
        if let (Some(train), Some(eval)) = (&train_env, &eval_env) {
            check_fits(train.as_ref(), eval.as_ref(), "eval.env")?;
        }
        if let Some(train) = &train_env {
            self.policy.encoder.for_space(train.observation_space())?;
        }
        match &train_env {
            Some(train) => self.check_work(train.as_ref(), eval_env.as_deref()),
            None => Ok(()),
        }
    }

    /// Builds the training environment with the uploaded model (for
    /// `learned:` ids), checking it against the evaluation environment.
    pub fn check_model(&self, model: Option<&Arc<DynamicsModel>>) -> Result<Box<dyn Env>, SpecError> {
        if self.env.is_learned() && model.is_none() {
            return Err(SpecError::new("env.id", format!("'{}': the model file was not uploaded with the job", self.env.id)));
        }
        let env = self.env.make("env", model)?;
        let eval_env = self.eval.env.as_ref().map(|e| e.make("eval.env", None)).transpose()?;
        if let Some(eval) = &eval_env {
            check_fits(env.as_ref(), eval.as_ref(), "eval.env")?;
        }
        self.policy.encoder.for_space(env.observation_space())?;
        self.check_work(env.as_ref(), eval_env.as_deref())?;
        Ok(env)
    }

    /// Checks that demonstrations fit this job's environment (as
    /// [`PolicySpec::check_model`] built it) and takes the first
    /// `demos.episodes` of them.
    pub fn check_demos(&self, mut demos: Demos, env: &dyn Env) -> Result<Demos, SpecError> {
        let obs_dim = env.observation_space().flat_dim();
        if demos.obs_dim() != obs_dim {
            return Err(SpecError::new(
                "demos",
                format!("observation size {} does not match {}'s {}", demos.obs_dim(), self.env.id, obs_dim),
            ));
        }
        let (theirs, ours) = (&demos.action_space, env.action_space());
        if theirs.encoded_dim() != ours.encoded_dim() || theirs.is_discrete() != ours.is_discrete() {
            return Err(SpecError::new(
                "demos",
                format!("action space {} does not match {}'s {}", theirs.describe(), self.env.id, ours.describe()),
            ));
        }
        if let Some(n) = self.demos.as_ref().and_then(|d| d.episodes) {
            if n > demos.episodes.len() {
                return Err(SpecError::new(
                    "demos.episodes",
                    format!("must be in 1..={} (episodes in the file), got {n}", demos.episodes.len()),
                ));
            }
            demos.episodes.truncate(n);
        }
        Ok(demos)
    }
}

/// The policy trained in `train` must act in `eval`: the same observation
/// size and the same kind and size of action.
fn check_fits(train: &dyn Env, eval: &dyn Env, table: &str) -> Result<(), SpecError> {
    let (a, b) = (train.observation_space(), eval.observation_space());
    if a.flat_dim() != b.flat_dim() {
        return Err(SpecError::new(
            table,
            format!("observes {} numbers where the training environment observes {}", b.flat_dim(), a.flat_dim()),
        ));
    }
    let (a, b) = (train.action_space(), eval.action_space());
    if a.is_discrete() != b.is_discrete() || a.encoded_dim() != b.encoded_dim() {
        return Err(SpecError::new(table, format!("acts in {} where the training environment acts in {}", b.describe(), a.describe())));
    }
    Ok(())
}
