//! GridWorld-v0: a small grid with known dynamics and a known reward, the
//! ground truth for MaxEnt IRL (the one setting where a recovered reward can
//! be compared with the true one exactly).
//!
//! The agent moves up, down, left or right; with probability `slip` the move
//! goes in a uniformly random direction instead (a move into the border stays
//! put). The reward depends on the cell entered from: +1 in the goal corner
//! (bottom right), -1 on "lava" rows (every odd row, with one gap that
//! alternates between the right and the left end, making a zigzag), -0.1
//! elsewhere. Episodes start in a uniformly random cell, never terminate, and
//! are truncated after `max_episode_steps` (default 20). The observation is
//! the one-hot cell index.

use crate::env::{Env, EnvError, StepOutcome};
use crate::np_random::NpRandom;
use crate::space::Space;

/// GridWorld-v0's default TimeLimit, in steps (the `max_episode_steps` option overrides it).
pub const MAX_EPISODE_STEPS: u32 = 20;
/// Default `size` option: the grid's side in cells (5 × 5 = 25 states).
pub const DEFAULT_SIZE: usize = 5;
/// Default `slip` option: the probability that a move goes in a random direction.
pub const DEFAULT_SLIP: f64 = 0.1;

/// (row, column) moves of actions 0-3: up, down, left, right.
const MOVES: [(i64, i64); 4] = [(-1, 0), (1, 0), (0, -1), (0, 1)];

/// The grid's layout and dynamics, shared by the environment and by the
/// dynamic-programming code that knows them.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    /// Side of the square grid, in cells (the `size` option, 2 to 30). Cell
    /// (row, column) is state `row * size + column`, its one-hot index.
    pub size: usize,
    /// Probability in [0, 1] that a move goes in a direction drawn uniformly
    /// from all four (the intended one included) instead.
    pub slip: f64,
}

impl Grid {
    /// Number of cells, `size²`: the states, and the length of the one-hot observation.
    pub fn num_states(&self) -> usize {
        self.size * self.size
    }

    /// Number of actions: 4 (up, down, left, right).
    pub fn num_actions(&self) -> usize {
        MOVES.len()
    }

    /// The true reward of being in each cell.
    pub fn true_reward(&self) -> Vec<f64> {
        let n = self.size;
        (0..n * n)
            .map(|s| {
                let (row, col) = (s / n, s % n);
                let gap = if (row / 2) % 2 == 0 { n - 1 } else { 0 };
                if row == n - 1 && col == n - 1 {
                    1.0
                } else if row % 2 == 1 && col != gap {
                    -1.0
                } else {
                    -0.1
                }
            })
            .collect()
    }

    fn moved(&self, s: usize, a: usize) -> usize {
        let n = self.size as i64;
        let (row, col) = ((s as i64) / n, (s as i64) % n);
        let (r, c) = (row + MOVES[a].0, col + MOVES[a].1);
        if r < 0 || r >= n || c < 0 || c >= n { s } else { (r * n + c) as usize }
    }

    /// P(s' | s, a) as `[s][a][s']`.
    pub fn transitions(&self) -> Vec<Vec<Vec<f64>>> {
        let (ns, na) = (self.num_states(), self.num_actions());
        (0..ns)
            .map(|s| {
                (0..na)
                    .map(|a| {
                        let mut p = vec![0.0; ns];
                        p[self.moved(s, a)] += 1.0 - self.slip;
                        for b in 0..na {
                            p[self.moved(s, b)] += self.slip / na as f64;
                        }
                        p
                    })
                    .collect()
            })
            .collect()
    }
}

/// GridWorld-v0 on a [`Grid`] (see the module doc), without its TimeLimit: `make` adds it.
pub struct GridWorld {
    grid: Grid,
    reward: Vec<f64>,
    state: usize,
    rng: NpRandom,
    observation_space: Space,
    action_space: Space,
}

impl GridWorld {
    /// An environment on `grid`, rewarded by [`Grid::true_reward`]. Call `reset`
    /// before stepping: until then the agent stands in cell 0.
    pub fn new(grid: Grid) -> Self {
        let ns = grid.num_states();
        Self {
            reward: grid.true_reward(),
            state: 0,
            rng: NpRandom::new(0),
            observation_space: Space::uniform_box(ns, 0.0, 1.0),
            action_space: Space::Discrete { n: grid.num_actions() },
            grid,
        }
    }

    fn write_obs(&self, obs: &mut [f32]) {
        obs.fill(0.0);
        obs[self.state] = 1.0;
    }
}

impl Env for GridWorld {
    fn id(&self) -> &str {
        "GridWorld-v0"
    }
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = NpRandom::new(seed);
        }
        self.state = ((self.rng.random() * self.grid.num_states() as f64) as usize).min(self.grid.num_states() - 1);
        self.write_obs(obs);
    }

    fn reward_function(&self, obs: &[f32], _action: &[f32]) -> Option<f64> {
        let cell = obs.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i)?;
        self.reward.get(cell).copied()
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.action_space.check_action(action).map_err(|e| EnvError::InvalidAction { env: self.id().into(), message: e.0 })?;
        let reward = self.reward[self.state];
        let intended = action[0] as usize;
        let direction = if self.rng.random() < self.grid.slip { ((self.rng.random() * 4.0) as usize).min(3) } else { intended };
        self.state = self.grid.moved(self.state, direction);
        self.write_obs(obs);
        Ok(StepOutcome { reward, terminated: false, truncated: false })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transitions_are_distributions_and_walls_hold() {
        let grid = Grid { size: 3, slip: 0.2 };
        let p = grid.transitions();
        for row in &p {
            for dist in row {
                assert!((dist.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            }
        }
        // From the top-left corner, "up" stays put with 1 - slip + 2 slip / 4.
        assert!((p[0][0][0] - (0.8 + 0.1)).abs() < 1e-12);
        assert!((p[0][3][1] - (0.8 + 0.05)).abs() < 1e-12);
    }

    #[test]
    fn reward_layout_has_a_goal_and_lava_with_gaps() {
        let r = Grid { size: 5, slip: 0.0 }.true_reward();
        assert_eq!(r[24], 1.0);
        // Row 1: lava except its right end; row 3: except its left end.
        assert_eq!(&r[5..10], &[-1.0, -1.0, -1.0, -1.0, -0.1]);
        assert_eq!(&r[15..20], &[-0.1, -1.0, -1.0, -1.0, -1.0]);
    }
}
