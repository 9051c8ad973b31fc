//! `irl demos teleop`: a person flies uav-landing from the keyboard in a
//! terminal, and the completed episodes become a demo file.
//!
//! The view is top-down (forward, +x, is up the screen; +y is left), with the
//! pad, the craft, and altitude, speed and distance readouts. Terminals send
//! no key-release events, only a key's repeats while it is held, so a press
//! sets that axis's rate command for a short hold; holding a key keeps it
//! on. The actions are rate commands, so a released stick would hold the
//! craft's lean and it would run off: like a self-levelling stick, an axis
//! with no key held commands the rate that levels the craft (its lean times
//! `LEVELLING`), and that is the action recorded. The simulator runs on its clock (`clock_speed`,
//! 1 = real time), so the pilot has the time a real landing gives.
//!
//! Only completed episodes are kept (ended by touchdown, by leaving the box
//! or at the time limit, not by quitting), and the file is rewritten
//! atomically after each one, so quitting or a crash loses at most the
//! episode in flight.

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use crossterm::{cursor, execute, queue, style, terminal};
use irl_core::Segment;
use irl_core::demos::Demos;
use irl_core::envs::uav_landing;
use serde_json::{Map, Value};

/// How long one key press holds its command.
const HOLD: Duration = Duration::from_millis(250);
/// The command a held key gives, of the [-1, 1] range.
const STICK: f32 = 0.6;
/// A released axis commands this much rate (rad/s) per rad of lean, back to level.
const LEVELLING: f32 = 2.0;
const VIEW_COLS: usize = 61;
const VIEW_ROWS: usize = 25;

/// Puts the terminal back however the session ends.
struct TerminalGuard;

impl TerminalGuard {
    fn enter() -> anyhow::Result<Self> {
        terminal::enable_raw_mode().context("teleop needs a terminal (raw mode failed)")?;
        execute!(std::io::stdout(), terminal::EnterAlternateScreen, cursor::Hide)?;
        Ok(Self)
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        let _ = execute!(std::io::stdout(), cursor::Show, terminal::LeaveAlternateScreen);
        let _ = terminal::disable_raw_mode();
    }
}

/// One stick axis: the command of the last press until its hold runs out,
/// then self-levelling.
#[derive(Default)]
struct Axis {
    value: f32,
    until: Option<Instant>,
}

impl Axis {
    fn press(&mut self, value: f32, now: Instant) {
        self.value = value;
        self.until = Some(now + HOLD);
    }
    /// The command now, for a craft leaning by `angle` on this axis.
    fn current(&mut self, now: Instant, angle: f32) -> f32 {
        match self.until {
            Some(t) if now < t => self.value,
            _ => {
                self.until = None;
                (-LEVELLING * angle / uav_landing::MAX_RATE as f32).clamp(-1.0, 1.0)
            }
        }
    }
}

enum Input {
    Fly,
    Quit,
}

fn read_keys(roll: &mut Axis, pitch: &mut Axis, wait: Duration) -> anyhow::Result<Input> {
    let deadline = Instant::now() + wait;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if !event::poll(left)? {
            return Ok(Input::Fly);
        }
        if let Event::Key(key) = event::read()? {
            if key.kind == KeyEventKind::Release {
                continue;
            }
            let now = Instant::now();
            match key.code {
                // Forward is +x: pitch nose-down. Left is +y: roll left (negative).
                KeyCode::Up | KeyCode::Char('w') => pitch.press(STICK, now),
                KeyCode::Down | KeyCode::Char('s') => pitch.press(-STICK, now),
                KeyCode::Left | KeyCode::Char('a') => roll.press(-STICK, now),
                KeyCode::Right | KeyCode::Char('d') => roll.press(STICK, now),
                KeyCode::Char('q') | KeyCode::Esc => return Ok(Input::Quit),
                KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => return Ok(Input::Quit),
                _ => {}
            }
        }
    }
}

struct Status<'a> {
    episode: usize,
    episodes: usize,
    kept: usize,
    landed: usize,
    last: &'a str,
    command: (f32, f32),
}

fn draw(obs: &[f32], half_width: f64, status: &Status) -> anyhow::Result<()> {
    let (x, y, z) = (obs[0] as f64, obs[1] as f64, obs[2] as f64);
    let (pad_x, pad_y) = (x + obs[12] as f64, y + obs[13] as f64);
    let radius = obs[14] as f64;
    let metres_per_col = 2.0 * half_width / (VIEW_COLS - 1) as f64;
    let metres_per_row = 2.0 * half_width / (VIEW_ROWS - 1) as f64;
    // Screen column from y (left is +y), row from x (up is +x).
    let to_screen = |wx: f64, wy: f64| -> (i64, i64) {
        let col = ((half_width - wy) / metres_per_col).round() as i64;
        let row = ((half_width - wx) / metres_per_row).round() as i64;
        (col, row)
    };
    let mut grid = vec![vec![' '; VIEW_COLS]; VIEW_ROWS];
    for (row, line) in grid.iter_mut().enumerate() {
        for (col, cell) in line.iter_mut().enumerate() {
            let wx = half_width - row as f64 * metres_per_row;
            let wy = half_width - col as f64 * metres_per_col;
            if ((wx - pad_x).powi(2) + (wy - pad_y).powi(2)).sqrt() <= radius {
                *cell = 'O';
            } else if col == 0 || col == VIEW_COLS - 1 || row == 0 || row == VIEW_ROWS - 1 {
                *cell = '.';
            }
        }
    }
    let (col, row) = to_screen(x, y);
    if (0..VIEW_COLS as i64).contains(&col) && (0..VIEW_ROWS as i64).contains(&row) {
        grid[row as usize][col as usize] = '+';
    }
    let speed = (obs[3] as f64).hypot(obs[4] as f64);
    let distance = (obs[12] as f64).hypot(obs[13] as f64);
    let mut out = std::io::stdout();
    queue!(out, terminal::Clear(terminal::ClearType::All), cursor::MoveTo(0, 0))?;
    let lines = [
        format!(
            "uav-landing teleop  episode {}/{}  kept {}  landed {}  last: {}",
            status.episode, status.episodes, status.kept, status.landed, status.last
        ),
        format!("altitude {z:5.2} m  descent {:5.2} m/s  ground speed {speed:4.2} m/s  to pad {distance:5.2} m", -obs[5]),
        format!(
            "arrows/WASD lean (forward is up; release to level), q quits   command roll {:+.1} pitch {:+.1}",
            status.command.0, status.command.1
        ),
    ];
    for line in lines {
        queue!(out, style::Print(line), cursor::MoveToNextLine(1))?;
    }
    for line in grid {
        queue!(out, style::Print(line.into_iter().collect::<String>()), cursor::MoveToNextLine(1))?;
    }
    out.flush()?;
    Ok(())
}

/// Flies up to `episodes` episodes with the keyboard and keeps the completed
/// ones in `out` (rewritten after each). Returns how many were kept.
pub(crate) fn teleop(env_options: &Map<String, Value>, episodes: usize, seed: u64, out: &Path) -> anyhow::Result<usize> {
    if episodes == 0 {
        bail!("--episodes: must be at least 1");
    }
    let mut env = irl_core::envs::make(uav_landing::ID, env_options)?;
    let Some(step_time) = env.real_time_step() else {
        bail!("--option clock_speed: teleop needs a clock (clock_speed > 0; 1 is real time)");
    };
    // The view spans the bounding box, which the observation space declares for x.
    let irl_core::Space::Box { high, .. } = env.observation_space() else { bail!("{} observes a box", uav_landing::ID) };
    let half_width = high[0] as f64;
    let mut demos = Demos {
        env_id: uav_landing::ID.into(),
        observation_space: env.observation_space().clone(),
        action_space: env.action_space().clone(),
        episodes: vec![],
    };
    let mut obs = vec![0f32; env.observation_space().flat_dim()];
    let mut landed = 0;
    let mut last = String::from("-");
    let _guard = TerminalGuard::enter()?;
    for k in 0..episodes {
        env.reset(Some(seed.wrapping_add(k as u64)), &mut obs);
        let (mut roll, mut pitch) = (Axis::default(), Axis::default());
        let mut episode = Segment { starts_episode: true, ..Default::default() };
        let mut due = Instant::now();
        loop {
            let now = Instant::now();
            let command = (roll.current(now, obs[6]), pitch.current(now, obs[7]));
            let status = Status { episode: k + 1, episodes, kept: demos.episodes.len(), landed, last: &last, command };
            draw(&obs, half_width, &status)?;
            due += step_time;
            if let Input::Quit = read_keys(&mut roll, &mut pitch, due.saturating_duration_since(Instant::now()))? {
                return Ok(demos.episodes.len());
            }
            let action = [command.0, command.1];
            let seen = obs.clone();
            let step = env.step(&action, &mut obs)?;
            episode.push_step(&seen, &action, 0.0, step.reward);
            if step.done() {
                episode.end_episode(&obs, &step, env.as_ref());
                let success = episode.episode_metrics.iter().any(|(name, v)| name == "success" && *v > 0.5);
                landed += success as usize;
                let error = episode.episode_metrics.iter().find(|(name, _)| name == "touchdown_error").map_or(f64::NAN, |(_, v)| *v);
                last = format!("{} {:.2} m from the centre", if success { "landed" } else { "missed" }, error);
                demos.episodes.push(episode);
                demos.save(out)?;
                break;
            }
        }
    }
    Ok(demos.episodes.len())
}
