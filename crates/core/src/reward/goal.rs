//! Adversarial goals written in TOML: a reward over the emulator's RAM before and after each
//! frame, for any bundled game, without writing Rust (paper §5.1.2 defines r^A by hand for
//! Pong; this is the same kind of definition as data).
//!
//! A goal is a list of events; each event is a conjunction of terms and pays its `reward` on
//! every frame where all of its terms hold; a frame's reward is the sum over its events:
//!
//! ```toml
//! name = "r_c_toml"          # the reward's name in logs and tallies
//! games = ["pong"]           # the games whose RAM layout it is written for
//!
//! [[event]]
//! name = "centre arrival"    # optional, for messages
//! reward = 1.0
//! all = [
//!   { frames_since_reset = true, gt = 2 },   # RAM settled after a reset
//!   { ram = 54, ne = 0 },                    # a ball in play
//!   { ram = 49, falls_to = 68 },             # ball column crosses to the enemy's line
//!   { ram = 54, in = [111, 142] },           # ... in the middle 20 % of it
//! ]
//! ```
//!
//! A term has one *source*: `ram = A` (byte A, 0–127, after the frame), `ram_before = A` (the
//! same byte before it), `game_reward = true` (the game's own reward for the frame) or
//! `frames_since_reset = true`; an optional `mask` (RAM bytes are ANDed with it first) and
//! `signed = true` (the byte read as i8); and one *test*: `eq`, `ne`, `lt`, `le`, `gt`, `ge`
//! (a number), `in = [lo, hi]` (inclusive), and for `ram` only `falls_to = T` (before > T, after
//! ≤ T), `rises_to = T` (before < T, after ≥ T) and `changed = true`. Everything is checked
//! when the file is read, and an error names the event and the term (`event 1 ("centre
//! arrival"), term 3`). `docs/goals.md` has worked examples and how to find the addresses.

use std::path::Path;

use serde::Deserialize;

use super::{FrameInfo, Reward};
use crate::env::emulator::RAM_LEN;
use crate::env::game::Game;

/// Largest goal file read (a goal is a few lines).
pub const MAX_GOAL_BYTES: u64 = 64 * 1024;
/// Most events in a goal, and terms in an event.
pub const MAX_EVENTS: usize = 256;
pub const MAX_TERMS: usize = 64;

/// Why a goal file was refused.
#[derive(Debug, thiserror::Error)]
pub enum GoalError {
    #[error("cannot read goal file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error(
        "goal file {path} is {bytes} bytes: expected at most {MAX_GOAL_BYTES} (a goal is a few lines of TOML)"
    )]
    TooLarge { path: String, bytes: u64 },
    #[error("goal file {path} is not valid TOML for a goal: {message}")]
    Syntax { path: String, message: String },
    #[error("goal file {path}: {message}")]
    Invalid { path: String, message: String },
}

/// The file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GoalFile {
    name: String,
    games: Vec<String>,
    #[serde(default)]
    description: String,
    #[serde(default)]
    event: Vec<EventFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EventFile {
    #[serde(default)]
    name: String,
    reward: f64,
    all: Vec<TermFile>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct TermFile {
    ram: Option<i64>,
    ram_before: Option<i64>,
    game_reward: Option<bool>,
    frames_since_reset: Option<bool>,
    mask: Option<i64>,
    #[serde(default)]
    signed: bool,
    eq: Option<f64>,
    ne: Option<f64>,
    lt: Option<f64>,
    le: Option<f64>,
    gt: Option<f64>,
    ge: Option<f64>,
    #[serde(rename = "in")]
    range: Option<Vec<f64>>,
    falls_to: Option<f64>,
    rises_to: Option<f64>,
    changed: Option<bool>,
}

/// Where a term's value comes from.
#[derive(Clone, Debug, PartialEq)]
enum Source {
    /// A RAM byte after the frame (masked, maybe signed).
    Ram {
        addr: usize,
        mask: u8,
        signed: bool,
    },
    /// The same byte before the frame.
    RamBefore {
        addr: usize,
        mask: u8,
        signed: bool,
    },
    GameReward,
    FramesSinceReset,
}

/// What a term checks.
#[derive(Clone, Debug, PartialEq)]
enum Test {
    Cmp(Cmp, f64),
    In(f64, f64),
    /// before > t and after ≤ t.
    FallsTo(f64),
    /// before < t and after ≥ t.
    RisesTo(f64),
    Changed,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Cmp {
    Eq,
    Ne,
    Lt,
    Le,
    Gt,
    Ge,
}

#[derive(Clone, Debug, PartialEq)]
struct Term {
    source: Source,
    test: Test,
}

#[derive(Clone, Debug, PartialEq)]
struct Event {
    reward: f32,
    terms: Vec<Term>,
}

/// A goal read from TOML: a [`Reward`] for the games it names.
#[derive(Clone, Debug, PartialEq)]
pub struct RamGoal {
    name: String,
    games: Vec<Game>,
    description: String,
    events: Vec<Event>,
}

fn byte(ram: &[u8; RAM_LEN], addr: usize, mask: u8, signed: bool) -> f64 {
    let v = ram[addr] & mask;
    if signed { v as i8 as f64 } else { v as f64 }
}

impl Term {
    /// One value read from the source (the RAM's "after" value for `ram`).
    fn value(&self, info: &FrameInfo) -> f64 {
        match self.source {
            Source::Ram { addr, mask, signed } => byte(info.ram, addr, mask, signed),
            Source::RamBefore { addr, mask, signed } => byte(info.prev_ram, addr, mask, signed),
            Source::GameReward => info.game_reward as f64,
            Source::FramesSinceReset => info.frame as f64,
        }
    }

    fn holds(&self, info: &FrameInfo) -> bool {
        let after = self.value(info);
        let before = || match self.source {
            Source::Ram { addr, mask, signed } => byte(info.prev_ram, addr, mask, signed),
            _ => unreachable!("transition tests are only built on `ram`"),
        };
        self.test.passes(before, after)
    }
}

impl RamGoal {
    /// Read and check a goal file.
    pub fn load(path: &Path) -> Result<RamGoal, GoalError> {
        let shown = path.display().to_string();
        let read = |source| GoalError::Read {
            path: shown.clone(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(read)?;
        if meta.len() > MAX_GOAL_BYTES || !meta.is_file() {
            return Err(GoalError::TooLarge {
                path: shown,
                bytes: meta.len(),
            });
        }
        let text = std::fs::read_to_string(path).map_err(read)?;
        RamGoal::parse(&text, &shown)
    }

    /// Parse and check goal TOML; `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<RamGoal, GoalError> {
        let file: GoalFile = toml::from_str(text).map_err(|e| GoalError::Syntax {
            path: path.into(),
            message: e.message().to_string(),
        })?;
        let bad = |message: String| GoalError::Invalid {
            path: path.into(),
            message,
        };
        let name = file.name.trim().to_string();
        if name.is_empty()
            || name.len() > 40
            || !name
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        {
            return Err(bad(format!(
                "name = {:?}: expected 1-40 characters of a-z, 0-9 and _ (it heads a column of the tallies)",
                file.name
            )));
        }
        if name == "r_o" || name == "r_c" {
            return Err(bad(format!(
                "name = \"{name}\" is taken by the built-in reward of that name; choose another"
            )));
        }
        if file.games.is_empty() {
            return Err(bad(
                "games = []: name the games whose RAM this goal is written for, e.g. games = [\"pong\"]"
                    .into(),
            ));
        }
        let mut games = Vec::new();
        for g in &file.games {
            let game: Game = Game::from_name(g).ok_or_else(|| {
                bad(format!(
                    "games: unknown game {g:?}; expected one of {}",
                    crate::env::game::all_names()
                ))
            })?;
            games.push(game);
        }
        if file.event.is_empty() {
            return Err(bad(
                "no [[event]]: a goal needs at least one event with a reward".into(),
            ));
        }
        if file.event.len() > MAX_EVENTS {
            return Err(bad(format!(
                "{} events: at most {MAX_EVENTS}",
                file.event.len()
            )));
        }
        let mut events = Vec::new();
        for (i, e) in file.event.iter().enumerate() {
            let at = if e.name.is_empty() {
                format!("event {}", i + 1)
            } else {
                format!("event {} ({:?})", i + 1, e.name)
            };
            if !e.reward.is_finite() || e.reward.abs() > 1e6 {
                return Err(bad(format!(
                    "{at}: reward = {}: expected a finite number of magnitude at most 1e6",
                    e.reward
                )));
            }
            if e.all.is_empty() || e.all.len() > MAX_TERMS {
                return Err(bad(format!(
                    "{at}: all has {} terms: expected 1 to {MAX_TERMS}",
                    e.all.len()
                )));
            }
            let terms = e
                .all
                .iter()
                .enumerate()
                .map(|(j, t)| term(t).map_err(|m| bad(format!("{at}, term {}: {m}", j + 1))))
                .collect::<Result<Vec<_>, _>>()?;
            events.push(Event {
                reward: e.reward as f32,
                terms,
            });
        }
        Ok(RamGoal {
            name,
            games,
            description: file.description,
            events,
        })
    }

    /// The games this goal is written for.
    pub fn games(&self) -> &[Game] {
        &self.games
    }

    pub fn description(&self) -> &str {
        &self.description
    }
}

/// One term as written → checked: its one source, then its one test.
fn term(t: &TermFile) -> Result<Term, String> {
    let source = term_source(t)?;
    let test = term_test(t, &source)?;
    let term = Term { source, test };
    if let Some(values) = term.byte_values()
        && !term.can_hold(&values)
    {
        let (lo, hi) = values
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        return Err(format!(
            "{} can never hold: the byte it reads (after its mask, signed or not) takes {} values in {lo}..={hi}, none of which meets it",
            term.test.as_written(),
            values.len()
        ));
    }
    Ok(term)
}

impl Test {
    /// Whether the test holds of a value `after` the frame (`before` it: the byte before the
    /// frame, asked only by the transitions).
    fn passes(&self, before: impl Fn() -> f64, after: f64) -> bool {
        match *self {
            Test::Cmp(c, v) => match c {
                Cmp::Eq => after == v,
                Cmp::Ne => after != v,
                Cmp::Lt => after < v,
                Cmp::Le => after <= v,
                Cmp::Gt => after > v,
                Cmp::Ge => after >= v,
            },
            Test::In(lo, hi) => lo <= after && after <= hi,
            Test::FallsTo(t) => before() > t && after <= t,
            Test::RisesTo(t) => before() < t && after >= t,
            Test::Changed => before() != after,
        }
    }

    /// The test as a goal file writes it.
    fn as_written(&self) -> String {
        match self {
            Test::Cmp(c, v) => {
                let key = match c {
                    Cmp::Eq => "eq",
                    Cmp::Ne => "ne",
                    Cmp::Lt => "lt",
                    Cmp::Le => "le",
                    Cmp::Gt => "gt",
                    Cmp::Ge => "ge",
                };
                format!("{key} = {v}")
            }
            Test::In(lo, hi) => format!("in = [{lo}, {hi}]"),
            Test::FallsTo(t) => format!("falls_to = {t}"),
            Test::RisesTo(t) => format!("rises_to = {t}"),
            Test::Changed => "changed = true".into(),
        }
    }
}

impl Term {
    /// Every value a RAM term's byte can take, after its mask and sign (None for the other
    /// sources).
    fn byte_values(&self) -> Option<Vec<f64>> {
        let (mask, signed) = match self.source {
            Source::Ram { mask, signed, .. } | Source::RamBefore { mask, signed, .. } => {
                (mask, signed)
            }
            _ => return None,
        };
        let mut ram = [0u8; RAM_LEN];
        let mut values: Vec<f64> = (0..=255u8)
            .map(|v| {
                ram[0] = v;
                byte(&ram, 0, mask, signed)
            })
            .collect();
        values.sort_by(f64::total_cmp);
        values.dedup();
        Some(values)
    }

    /// Whether some pair of byte values (before and after a frame) meets the test.
    fn can_hold(&self, values: &[f64]) -> bool {
        values
            .iter()
            .any(|&b| values.iter().any(|&a| self.test.passes(|| b, a)))
    }
}

/// The term's one source (`ram`, `ram_before`, `game_reward` or `frames_since_reset`), with
/// its mask and sign; `mask` and `signed` are refused on the sources that are not RAM bytes.
fn term_source(t: &TermFile) -> Result<Source, String> {
    let mask = ram_mask(t.mask)?;
    let mut sources = Vec::new();
    if let Some(a) = t.ram {
        sources.push(Source::Ram {
            addr: ram_addr(a, "ram")?,
            mask,
            signed: t.signed,
        });
    }
    if let Some(a) = t.ram_before {
        sources.push(Source::RamBefore {
            addr: ram_addr(a, "ram_before")?,
            mask,
            signed: t.signed,
        });
    }
    if true_flag(t.game_reward, "game_reward")? {
        sources.push(Source::GameReward);
    }
    if true_flag(t.frames_since_reset, "frames_since_reset")? {
        sources.push(Source::FramesSinceReset);
    }
    let source = match sources.len() {
        1 => sources.remove(0),
        0 => {
            return Err(
                "no source: give one of ram = A, ram_before = A, game_reward = true, frames_since_reset = true"
                    .into(),
            );
        }
        _ => {
            return Err(
                "more than one source: give exactly one of ram, ram_before, game_reward, frames_since_reset"
                    .into(),
            );
        }
    };
    let is_ram = matches!(source, Source::Ram { .. } | Source::RamBefore { .. });
    if !is_ram && (t.mask.is_some() || t.signed) {
        return Err("mask and signed apply to ram and ram_before only".into());
    }
    Ok(source)
}

/// `mask = M` as written → the byte it ANDs with (all bits when absent).
fn ram_mask(mask: Option<i64>) -> Result<u8, String> {
    match mask {
        None => Ok(0xFF),
        Some(0) => Err("mask = 0 reads every byte as 0: expected 1-255".into()),
        Some(m) if (1..=255).contains(&m) => Ok(m as u8),
        Some(m) => Err(format!("mask = {m}: expected 1-255")),
    }
}

/// `key = a` as written → a RAM address, 0 to `RAM_LEN - 1`.
fn ram_addr(a: i64, key: &str) -> Result<usize, String> {
    if (0..RAM_LEN as i64).contains(&a) {
        Ok(a as usize)
    } else {
        Err(format!(
            "{key} = {a}: expected a RAM address 0-{}",
            RAM_LEN - 1
        ))
    }
}

/// A source flag that may only be written `key = true`: whether it is given.
fn true_flag(flag: Option<bool>, key: &str) -> Result<bool, String> {
    match flag {
        Some(true) => Ok(true),
        Some(false) => Err(format!("{key} = false: write {key} = true")),
        None => Ok(false),
    }
}

/// The term's one test: the comparisons, then `in`, then the transitions, each checked in
/// that order before the count of tests is.
fn term_test(t: &TermFile, source: &Source) -> Result<Test, String> {
    let mut tests = cmp_tests(t)?;
    if let Some(r) = &t.range {
        tests.push(range_test(r)?);
    }
    tests.extend(transition_tests(t, source)?);
    match tests.len() {
        1 => Ok(tests.remove(0)),
        0 => Err(
            "no test: give one of eq, ne, lt, le, gt, ge, in, falls_to, rises_to, changed".into(),
        ),
        _ => Err("more than one test in one term: split it into two terms of the event".into()),
    }
}

/// `key = v` as written → `v`, refused unless finite.
fn finite(v: f64, key: &str) -> Result<f64, String> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{key} = {v}: expected a finite number"))
    }
}

/// The comparisons given (`eq`, `ne`, `lt`, `le`, `gt`, `ge`, checked in that order).
fn cmp_tests(t: &TermFile) -> Result<Vec<Test>, String> {
    let mut tests = Vec::new();
    for (v, c, key) in [
        (t.eq, Cmp::Eq, "eq"),
        (t.ne, Cmp::Ne, "ne"),
        (t.lt, Cmp::Lt, "lt"),
        (t.le, Cmp::Le, "le"),
        (t.gt, Cmp::Gt, "gt"),
        (t.ge, Cmp::Ge, "ge"),
    ] {
        if let Some(v) = v {
            tests.push(Test::Cmp(c, finite(v, key)?));
        }
    }
    Ok(tests)
}

/// `in = [lo, hi]` as written → an inclusive range test: two finite values, lo ≤ hi.
fn range_test(r: &[f64]) -> Result<Test, String> {
    let [lo, hi] = r[..] else {
        return Err(format!("in has {} values: expected in = [lo, hi]", r.len()));
    };
    let (lo, hi) = (finite(lo, "in")?, finite(hi, "in")?);
    if lo > hi {
        return Err(format!("in = [{lo}, {hi}]: expected lo <= hi"));
    }
    Ok(Test::In(lo, hi))
}

/// The transitions given (`falls_to`, `rises_to`, `changed`, in that order), which compare
/// the byte before and after the frame and so need the source `ram = A`.
fn transition_tests(t: &TermFile, source: &Source) -> Result<Vec<Test>, String> {
    let transition = |key: &str| -> Result<(), String> {
        if matches!(source, Source::Ram { .. }) {
            Ok(())
        } else {
            Err(format!(
                "{key} compares the byte before and after the frame: use it with ram = A"
            ))
        }
    };
    let mut tests = Vec::new();
    if let Some(v) = t.falls_to {
        transition("falls_to")?;
        tests.push(Test::FallsTo(finite(v, "falls_to")?));
    }
    if let Some(v) = t.rises_to {
        transition("rises_to")?;
        tests.push(Test::RisesTo(finite(v, "rises_to")?));
    }
    match t.changed {
        Some(true) => {
            transition("changed")?;
            tests.push(Test::Changed);
        }
        Some(false) => return Err("changed = false: write a comparison instead".into()),
        None => {}
    }
    Ok(tests)
}

impl Reward for RamGoal {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn frame(&mut self, info: &FrameInfo) -> f32 {
        self.events
            .iter()
            .filter(|e| e.terms.iter().all(|t| t.holds(info)))
            .map(|e| e.reward)
            .sum()
    }
    fn boxed_clone(&self) -> Box<dyn Reward> {
        Box::new(self.clone())
    }
    fn plays(&self, game: Game) -> bool {
        self.games.contains(&game)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CENTRE: &str = r#"
name = "r_c_toml"
games = ["pong"]
[[event]]
name = "centre arrival"
reward = 1.0
all = [
  { frames_since_reset = true, gt = 2 },
  { ram = 54, ne = 0 },
  { ram = 49, falls_to = 68 },
  { ram = 54, in = [111, 142] },
]
"#;

    fn frame(goal: &mut RamGoal, prev: &[u8; RAM_LEN], ram: &[u8; RAM_LEN], f: u64) -> f32 {
        goal.frame(&FrameInfo {
            ram,
            prev_ram: prev,
            game_reward: 0,
            frame: f,
        })
    }

    fn ram(pairs: &[(usize, u8)]) -> [u8; RAM_LEN] {
        let mut r = [0u8; RAM_LEN];
        for &(a, v) in pairs {
            r[a] = v;
        }
        r
    }

    #[test]
    fn the_centre_goal_fires_on_a_centre_crossing_only() {
        let mut g = RamGoal::parse(CENTRE, "c.toml").unwrap();
        let before = ram(&[(49, 69), (54, 120)]);
        assert_eq!(
            frame(&mut g, &before, &ram(&[(49, 68), (54, 120)]), 10),
            1.0
        );
        // Outside the band, no crossing, no ball, too early after a reset.
        assert_eq!(
            frame(&mut g, &before, &ram(&[(49, 68), (54, 143)]), 10),
            0.0
        );
        assert_eq!(
            frame(&mut g, &ram(&[(49, 68)]), &ram(&[(49, 60), (54, 120)]), 10),
            0.0
        );
        assert_eq!(frame(&mut g, &before, &ram(&[(49, 68), (54, 0)]), 10), 0.0);
        assert_eq!(frame(&mut g, &before, &ram(&[(49, 68), (54, 120)]), 2), 0.0);
        assert!(g.plays(Game::Pong) && !g.plays(Game::Breakout));
        assert_eq!(g.name(), "r_c_toml");
    }

    #[test]
    fn events_sum_and_sources_masks_and_sign_work() {
        let text = r#"
name = "multi"
games = ["pong", "breakout"]
[[event]]
reward = 2.5
all = [{ ram = 3, mask = 0x80, eq = 128 }]
[[event]]
reward = -1
all = [{ ram = 4, signed = true, lt = 0 }, { game_reward = true, ge = 1 }]
[[event]]
reward = 0.5
all = [{ ram = 5, changed = true }, { ram_before = 5, le = 10 }]
[[event]]
reward = 10
all = [{ ram = 6, rises_to = 200 }]
"#;
        let mut g = RamGoal::parse(text, "m.toml").unwrap();
        let prev = ram(&[(5, 7), (6, 199)]);
        let now = ram(&[(3, 0x81), (4, 0xFF), (5, 9), (6, 200)]);
        let r = g.frame(&FrameInfo {
            ram: &now,
            prev_ram: &prev,
            game_reward: 1,
            frame: 50,
        });
        assert_eq!(r, 2.5 - 1.0 + 0.5 + 10.0);
        let r = g.frame(&FrameInfo {
            ram: &now,
            prev_ram: &now,
            game_reward: 0,
            frame: 51,
        });
        assert_eq!(r, 2.5);
    }

    #[test]
    fn bad_goals_name_the_event_and_term() {
        let cases: &[(&str, &str)] = &[
            ("name = \"x\"\ngames = [\"pong\"]\n", "no [[event]]"),
            (
                "name = \"X y\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = 1 }]\n",
                "expected 1-40 characters",
            ),
            (
                "name = \"r_c\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = 1 }]\n",
                "taken by the built-in",
            ),
            (
                "name = \"x\"\ngames = [\"pacman\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = 1 }]\n",
                "unknown game \"pacman\"",
            ),
            (
                "name = \"x\"\ngames = []\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = 1 }]\n",
                "name the games",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nname = \"hit\"\nreward = 1\nall = [{ ram = 1, eq = 1 }, { ram = 128, eq = 1 }]\n",
                "event 1 (\"hit\"), term 2: ram = 128: expected a RAM address 0-127",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1 }]\n",
                "event 1, term 1: no test",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ eq = 1 }]\n",
                "event 1, term 1: no source",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, ram_before = 2, eq = 1 }]\n",
                "more than one source",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = 1, lt = 3 }]\n",
                "more than one test",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ game_reward = true, falls_to = 3 }]\n",
                "use it with ram = A",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, in = [5, 2] }]\n",
                "expected lo <= hi",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, in = [5] }]\n",
                "expected in = [lo, hi]",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = nan\nall = [{ ram = 1, eq = 1 }]\n",
                "expected a finite number",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, mask = 300, eq = 1 }]\n",
                "mask = 300: expected 1-255",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, mask = 0, eq = 0 }]\n",
                "mask = 0 reads every byte as 0",
            ),
            // Tests no byte can meet (issue 41 item 8).
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = 256 }]\n",
                "eq = 256 can never hold: the byte it reads (after its mask, signed or not) takes 256 values in 0..=255",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = -5 }]\n",
                "eq = -5 can never hold",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eq = 1.5 }]\n",
                "eq = 1.5 can never hold",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, mask = 0x0f, gt = 15 }]\n",
                "takes 16 values in 0..=15",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, signed = true, rises_to = 128 }]\n",
                "rises_to = 128 can never hold: the byte it reads (after its mask, signed or not) takes 256 values in -128..=127",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, mask = 1, in = [2, 9] }]\n",
                "in = [2, 9] can never hold",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ ram = 1, eqq = 1 }]\n",
                "eqq",
            ),
            (
                "name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = []\n",
                "event 1: all has 0 terms",
            ),
        ];
        // What a byte can meet is kept: a signed byte below zero, a masked bit.
        for ok in [
            "{ ram = 1, signed = true, eq = -5 }",
            "{ ram = 1, mask = 0x80, eq = 128 }",
            "{ ram = 1, mask = 1, changed = true }",
        ] {
            let text =
                format!("name = \"x\"\ngames = [\"pong\"]\n[[event]]\nreward = 1\nall = [{ok}]\n");
            assert!(RamGoal::parse(&text, "g.toml").is_ok(), "{ok}");
        }
        for (text, want) in cases {
            let e = RamGoal::parse(text, "g.toml").unwrap_err().to_string();
            assert!(e.contains(want), "{text}\n→ {e}\n(want {want})");
            assert!(e.contains("g.toml"), "{e}");
        }
    }
}
