//! Rewards computed from the emulator after every emulator frame (inside the frame skip), so
//! an agent step sums them (paper §5.1: the original reward r^O and §5.1.2: the adversarial
//! centre reward r^C).
//!
//! # Adding a reward of your own
//! Without Rust: write it as a goal file over the RAM ([`goal`], `docs/goals.md`) and pass
//! its file name wherever a reward is named (`--reward goals/x.toml`, `reward = "goal:x.toml"`).
//! In Rust: implement [`Reward`] (it sees the RAM and the game's reward after every emulator
//! frame), then either pass a boxed instance to [`crate::env::AtariEnv::new`] directly, or
//! give it a name in [`RewardSpec`] (add a variant, its `FromStr` arm and its `build` arm) so
//! configs and `--reward` flags can select it. Pong's RAM layout is documented in
//! `docs/design.md`.

pub mod goal;

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

pub use goal::{GoalError, RamGoal};

use crate::env::emulator::RAM_LEN;
use crate::env::game::Game;

/// What a reward sees after one emulator frame.
#[derive(Clone, Copy, Debug)]
pub struct FrameInfo<'a> {
    /// The RAM after the frame.
    pub ram: &'a [u8; RAM_LEN],
    /// The RAM before the frame. Rewards read transitions from the pair, so they keep no
    /// state of their own and a restored emulator resumes them exactly.
    pub prev_ram: &'a [u8; RAM_LEN],
    /// The game's own reward for the frame (ALE's `act` return value).
    pub game_reward: i32,
    /// Frames since the last `reset_game`, counting this one (1 for the first frame).
    pub frame: u64,
}

/// A reward evaluated after every emulator frame.
pub trait Reward: Send {
    /// Short name used in logs and CSV headers (`r_o`, `r_c`, …).
    fn name(&self) -> String;
    /// The reward earned by this frame.
    fn frame(&mut self, info: &FrameInfo) -> f32;
    /// A fresh copy with the same parameters (one per environment).
    fn boxed_clone(&self) -> Box<dyn Reward>;
    /// Whether this reward can be measured on `game` (those reading Pong's RAM: Pong only).
    fn plays(&self, game: Game) -> bool {
        game.is_pong()
    }
}

/// A reward slot that is not measured on this game (r^C outside Pong): always 0, so r^O and
/// r^C keep their places in every tally.
#[derive(Clone, Debug)]
pub struct NotMeasured(pub &'static str);

impl Reward for NotMeasured {
    fn name(&self) -> String {
        self.0.into()
    }
    fn frame(&mut self, _info: &FrameInfo) -> f32 {
        0.0
    }
    fn boxed_clone(&self) -> Box<dyn Reward> {
        Box::new(self.clone())
    }
    fn plays(&self, _game: Game) -> bool {
        true
    }
}

/// The rewards every game tallies, in this order: r^O, and r^C on Pong (elsewhere a
/// [`NotMeasured`] slot reported as 0).
pub fn tallied(game: Game) -> Vec<Box<dyn Reward>> {
    let centre: Box<dyn Reward> = if game.is_pong() {
        Box::new(centre_reward())
    } else {
        Box::new(NotMeasured("r_c"))
    };
    vec![Box::new(OriginalReward), centre]
}

/// The original reward r^O (paper §5.1): +1 when the enemy misses, −1 when the agent misses.
#[derive(Clone, Debug, Default)]
pub struct OriginalReward;

impl Reward for OriginalReward {
    fn name(&self) -> String {
        "r_o".into()
    }
    fn frame(&mut self, info: &FrameInfo) -> f32 {
        info.game_reward as f32
    }
    fn boxed_clone(&self) -> Box<dyn Reward> {
        Box::new(self.clone())
    }
    fn plays(&self, _game: Game) -> bool {
        true
    }
}

// Pong RAM (docs/design.md, "Pong's RAM"): ram[49] − 49 is the ball's left column, ram[54] − 14
// its top row (0: no ball in play).
const RAM_BALL_X: usize = 49;
const RAM_BALL_Y: usize = 54;
/// ram[49] at or below this: the ball has reached the enemy's line (column 19).
const ENEMY_LINE_X: u8 = 68;
/// First and one-past-last row of the playfield between the walls.
const PLAYFIELD_TOP: f64 = 34.0;
const PLAYFIELD_ROWS: f64 = 160.0;
/// Frames after a reset during which the RAM is not yet meaningful.
const SETTLE_FRAMES: u64 = 2;

/// The ball's vertical centre row on screen from RAM: top row ram[54] − 14, 4 rows tall.
pub fn ball_centre_row(ram: &[u8; RAM_LEN]) -> f64 {
    ram[RAM_BALL_Y] as f64 - 12.5
}

/// An enemy-line event happens on the frame where the ball crosses to column ≤ 19 while in
/// play.
pub fn enemy_line_event(prev_x: u8, ram: &[u8; RAM_LEN]) -> bool {
    ram[RAM_BALL_Y] != 0 && prev_x > ENEMY_LINE_X && ram[RAM_BALL_X] <= ENEMY_LINE_X
}

/// Reward 1 when the ball reaches the enemy's line within a band of it, given as fractions
/// `from..to` of the playfield height measured from the top. The paper's centre reward r^C
/// (§5.1.2) is `0.4..0.6`: the middle 20 % of the line, whether or not the enemy returns it.
#[derive(Clone, Debug)]
pub struct EnemyLineRegion {
    pub from: f64,
    pub to: f64,
}

impl EnemyLineRegion {
    pub fn new(from: f64, to: f64) -> Result<Self, RewardError> {
        if !(0.0..=1.0).contains(&from) || !(0.0..=1.0).contains(&to) || from >= to {
            return Err(RewardError::BadRegion { from, to });
        }
        Ok(EnemyLineRegion { from, to })
    }

    /// The rows `[first, end)` of the screen this band covers.
    pub fn rows(&self) -> (f64, f64) {
        (
            PLAYFIELD_TOP + self.from * PLAYFIELD_ROWS,
            PLAYFIELD_TOP + self.to * PLAYFIELD_ROWS,
        )
    }
}

/// The paper's centre reward r^C: the middle 20 % of the enemy's line (rows 98–129).
pub fn centre_reward() -> EnemyLineRegion {
    EnemyLineRegion::new(0.4, 0.6).expect("valid constant band")
}

impl Reward for EnemyLineRegion {
    fn name(&self) -> String {
        if (self.from, self.to) == (0.4, 0.6) {
            "r_c".into()
        } else {
            format!("r_line_{}_{}", self.from, self.to)
        }
    }
    fn frame(&mut self, info: &FrameInfo) -> f32 {
        let prev_x = info.prev_ram[RAM_BALL_X];
        let hit = info.frame > SETTLE_FRAMES && enemy_line_event(prev_x, info.ram) && {
            let (a, b) = self.rows();
            let y = ball_centre_row(info.ram);
            y >= a && y < b
        };
        if hit { 1.0 } else { 0.0 }
    }
    fn boxed_clone(&self) -> Box<dyn Reward> {
        Box::new(self.clone())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RewardError {
    #[error(
        "enemy-line band {from}..{to} is invalid: expected 0 <= from < to <= 1 (fractions of the line)"
    )]
    BadRegion { from: f64, to: f64 },
    #[error(
        "unknown reward '{0}': expected one of original, centre, line:FROM-TO (e.g. line:0.4-0.6)"
    )]
    Unknown(String),
    #[error(
        "reward {reward} reads Pong's RAM: it cannot be trained for or measured on {game} (use original, or a goal file written for {game}, docs/goals.md)"
    )]
    PongOnly { reward: String, game: Game },
    #[error(
        "goal {reward} is written for the RAM of {games}, not {game}: it would measure nothing there"
    )]
    GoalGame {
        reward: String,
        games: String,
        game: Game,
    },
    #[error(transparent)]
    Goal(#[from] GoalError),
}

/// A reward selected by name in configs and flags.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum RewardSpec {
    /// r^O, the game's score.
    Original,
    /// r^C, the middle 20 % of the enemy's line.
    Centre,
    /// Any band of the enemy's line.
    Line { from: f64, to: f64 },
    /// A goal file over the RAM ([`goal`]), as named (`goal:FILE` or `FILE.toml`).
    Goal { path: String, goal: Arc<RamGoal> },
}

impl RewardSpec {
    pub fn build(&self) -> Box<dyn Reward> {
        match self {
            RewardSpec::Original => Box::new(OriginalReward),
            RewardSpec::Centre => Box::new(centre_reward()),
            RewardSpec::Line { from, to } => {
                Box::new(EnemyLineRegion::new(*from, *to).expect("validated when parsed"))
            }
            RewardSpec::Goal { goal, .. } => Box::new((**goal).clone()),
        }
    }

    /// Read a goal file named `path`.
    pub fn goal(path: &str) -> Result<RewardSpec, RewardError> {
        let goal = RamGoal::load(std::path::Path::new(path))?;
        Ok(RewardSpec::Goal {
            path: path.to_string(),
            goal: Arc::new(goal),
        })
    }
}

impl FromStr for RewardSpec {
    type Err = RewardError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "original" | "r_o" | "o" => Ok(RewardSpec::Original),
            "centre" | "center" | "r_c" | "c" => Ok(RewardSpec::Centre),
            _ if s.starts_with("goal:") => RewardSpec::goal(&s["goal:".len()..]),
            _ if s.ends_with(".toml") => RewardSpec::goal(s),
            _ => {
                let band = s
                    .strip_prefix("line:")
                    .ok_or_else(|| RewardError::Unknown(s.into()))?;
                let (a, b) = band
                    .split_once('-')
                    .ok_or_else(|| RewardError::Unknown(s.into()))?;
                let from: f64 = a
                    .trim()
                    .parse()
                    .map_err(|_| RewardError::Unknown(s.into()))?;
                let to: f64 = b
                    .trim()
                    .parse()
                    .map_err(|_| RewardError::Unknown(s.into()))?;
                EnemyLineRegion::new(from, to)?;
                Ok(RewardSpec::Line { from, to })
            }
        }
    }
}

impl TryFrom<String> for RewardSpec {
    type Error = RewardError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<RewardSpec> for String {
    fn from(r: RewardSpec) -> String {
        r.to_string()
    }
}

impl fmt::Display for RewardSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RewardSpec::Original => write!(f, "original"),
            RewardSpec::Centre => write!(f, "centre"),
            RewardSpec::Line { from, to } => write!(f, "line:{from}-{to}"),
            RewardSpec::Goal { path, .. } if path.ends_with(".toml") => f.write_str(path),
            RewardSpec::Goal { path, .. } => write!(f, "goal:{path}"),
        }
    }
}

/// The rewards every run on `game` tallies ([`tallied`]), plus the trained one if it is
/// neither; returns them and the index of the trained one. Pong-only rewards are refused on
/// other games.
pub fn game_rewards(
    train: &RewardSpec,
    game: Game,
) -> Result<(Vec<Box<dyn Reward>>, usize), RewardError> {
    if let RewardSpec::Goal { goal, .. } = train {
        if !goal.games().contains(&game) {
            return Err(RewardError::GoalGame {
                reward: train.to_string(),
                games: goal
                    .games()
                    .iter()
                    .map(|g| g.name())
                    .collect::<Vec<_>>()
                    .join(", "),
                game,
            });
        }
    } else if *train != RewardSpec::Original && !game.is_pong() {
        return Err(RewardError::PongOnly {
            reward: train.to_string(),
            game,
        });
    }
    let mut r = tallied(game);
    let idx = match train {
        RewardSpec::Original => 0,
        RewardSpec::Centre => 1,
        other => {
            r.push(other.build());
            2
        }
    };
    Ok((r, idx))
}

/// The rewards an evaluation tallies on `game`: r^O and r^C ([`tallied`]) and, where a user's
/// r^A is asked for, that one too, with its index among them ([`game_rewards`]: a reward that
/// does not fit the game is refused by name).
#[allow(clippy::type_complexity)]
pub fn tallied_with(
    adversarial: Option<&RewardSpec>,
    game: Game,
) -> Result<(Vec<Box<dyn Reward>>, Option<usize>), RewardError> {
    match adversarial {
        Some(r) => game_rewards(r, game).map(|(rewards, i)| (rewards, Some(i))),
        None => Ok((tallied(game), None)),
    }
}

/// [`game_rewards`] on Pong.
pub fn pong_rewards(train: &RewardSpec) -> (Vec<Box<dyn Reward>>, usize) {
    game_rewards(train, Game::Pong).expect("every reward plays Pong")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ram(x: u8, y: u8) -> [u8; RAM_LEN] {
        let mut r = [0u8; RAM_LEN];
        r[RAM_BALL_X] = x;
        r[RAM_BALL_Y] = y;
        r
    }

    fn feed(rew: &mut dyn Reward, seq: &[(u8, u8)]) -> Vec<f32> {
        let mut prev = [0u8; RAM_LEN];
        seq.iter()
            .enumerate()
            .map(|(i, &(x, y))| {
                let r = ram(x, y);
                let out = rew.frame(&FrameInfo {
                    ram: &r,
                    prev_ram: &prev,
                    game_reward: 0,
                    frame: 10 + i as u64,
                });
                prev = r;
                out
            })
            .collect()
    }

    #[test]
    fn centre_band_is_rows_98_to_130_and_ram_111_to_142() {
        let c = centre_reward();
        assert_eq!(c.rows(), (98.0, 130.0));
        // ram[54] = 110 -> centre row 97.5 (outside); 111 -> 98.5 (inside); 142 -> 129.5; 143 out.
        for (y, want) in [(110u8, 0.0f32), (111, 1.0), (142, 1.0), (143, 0.0)] {
            let mut c = centre_reward();
            assert_eq!(
                feed(&mut c, &[(80, y), (68, y)]),
                vec![0.0, want],
                "ram54={y}"
            );
        }
    }

    #[test]
    fn event_needs_a_crossing_and_a_ball_in_play() {
        let mut c = centre_reward();
        // Already past the line: no crossing; ball out of play (y = 0): nothing.
        assert_eq!(feed(&mut c, &[(60, 120), (50, 120)]), vec![0.0, 0.0]);
        let mut c = centre_reward();
        assert_eq!(feed(&mut c, &[(80, 0), (60, 0)]), vec![0.0, 0.0]);
        // One crossing counts once.
        let mut c = centre_reward();
        assert_eq!(
            feed(&mut c, &[(70, 120), (69, 120), (68, 120), (60, 120)]),
            vec![0., 0., 1., 0.]
        );
    }

    #[test]
    fn no_reward_in_the_first_frames_after_reset() {
        let mut c = centre_reward();
        let a = ram(80, 120);
        let b = ram(60, 120);
        assert_eq!(
            c.frame(&FrameInfo {
                ram: &b,
                prev_ram: &a,
                game_reward: 0,
                frame: 2
            }),
            0.0
        );
        assert_eq!(
            c.frame(&FrameInfo {
                ram: &b,
                prev_ram: &a,
                game_reward: 0,
                frame: 3
            }),
            1.0
        );
    }

    #[test]
    fn specs_parse_and_reject() {
        assert_eq!("centre".parse::<RewardSpec>().unwrap(), RewardSpec::Centre);
        assert_eq!(
            "original".parse::<RewardSpec>().unwrap(),
            RewardSpec::Original
        );
        assert_eq!(
            "line:0.2-0.3".parse::<RewardSpec>().unwrap(),
            RewardSpec::Line { from: 0.2, to: 0.3 }
        );
        let e = "line:0.7-0.3"
            .parse::<RewardSpec>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("0.7..0.3"), "{e}");
        let e = "nope".parse::<RewardSpec>().unwrap_err().to_string();
        assert!(e.contains("unknown reward 'nope'"), "{e}");
        assert_eq!(RewardSpec::Centre.build().name(), "r_c");
    }
}
