//! `seqattack starts`: the protocol's expectation computed exactly, from every episode start.
//!
//! The paper's evaluation (§5.2.3) plays greedily, and Pong without sticky actions is
//! deterministic: an episode is decided by its agent and by the number n of NoopReset frames
//! that begin it (1..=30, drawn at every reset). A seed's 40 000-frame game is therefore a
//! chain of such episodes, the next one starting where the last ended, with starts drawn
//! independently and uniformly. Playing each start once (one episode, up to the protocol's
//! frames) gives a *start table*, from which follow without playing again:
//! - the r^C (and r^O) of any seed, by replaying its draws ([`StartTable::seed_game`]);
//! - the exact expectation over seeds, and the exact distribution of one seed's r^C and of
//!   the mean over k seeds ([`StartTable::distribution`]), by dynamic programming over the
//!   frame at which each episode begins.
//!
//! Five reported seeds sample thirty starts, weighted by how often each is drawn at frame 0
//! or after another episode; the expectation is what selecting on more and more validation
//! seeds converges to, reached without looking at any particular seed.

use std::collections::HashMap;

use anyhow::{Result, ensure};
use serde::{Deserialize, Serialize};

use crate::agent::Policy;
use crate::game::Game;
use seqattack_core::env::{AtariConfig, AtariEnv};
use seqattack_core::reward::RewardSpec;

/// A step of a start's episode that earned a reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardEvent {
    /// The emulator frame the step began at, counted from the reset (its no-ops included).
    pub frame: u64,
    pub r_o: f64,
    pub r_c: f64,
    /// The adversarial reward r^A, in a table played for one (`--adversarial-reward`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_a: Option<f64>,
}

/// Rewards summed over steps: r^O, r^C and r^A (0 where no r^A was measured).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Tally {
    pub r_o: f64,
    pub r_c: f64,
    pub r_a: f64,
}

impl std::ops::AddAssign for Tally {
    fn add_assign(&mut self, t: Tally) {
        self.r_o += t.r_o;
        self.r_c += t.r_c;
        self.r_a += t.r_a;
    }
}

/// One episode from one start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartTrace {
    /// NoopReset frames at the reset.
    pub noops: u32,
    /// Frames from the reset to the end of the episode's last step; `None` when the episode
    /// was still running after the frames played.
    pub episode_frames: Option<u64>,
    /// Frames played from the reset.
    pub frames: u64,
    /// Every step that earned r^O or r^C, in order.
    pub events: Vec<RewardEvent>,
}

impl StartTrace {
    /// The rewards of the steps that began before `frame` (counted from the reset).
    pub fn rewards_before(&self, frame: u64) -> Tally {
        let mut t = Tally::default();
        for e in self.events.iter().take_while(|e| e.frame < frame) {
            t += Tally {
                r_o: e.r_o,
                r_c: e.r_c,
                r_a: e.r_a.unwrap_or(0.0),
            };
        }
        t
    }

    /// The episode's totals over what was played.
    pub fn totals(&self) -> Tally {
        self.rewards_before(u64::MAX)
    }
}

/// Why a start table cannot answer.
#[derive(Debug, thiserror::Error)]
pub enum StartsError {
    #[error("the start table has {got} starts, expected one for each no-op count 1..={noop_max}")]
    Starts { got: usize, noop_max: u32 },
    #[error(
        "start {noops} was played for {played} frames and did not end, but the protocol needs {frames}"
    )]
    Short {
        noops: u32,
        played: u64,
        frames: u64,
    },
    #[error("start {noops} earned a non-integer r^C ({r_c}); its distribution needs whole units")]
    NotIntegral { noops: u32, r_c: f64 },
    #[error(
        "noop_max = {noop_max}: a start table covers the no-op counts 1..=noop_max, with noop_max in 1..={MAX_NOOP_MAX}"
    )]
    NoopMax { noop_max: u32 },
    #[error(
        "the start at index {index} is for {found} no-ops, expected {expected} (a table lists the starts 1..=noop_max once each, in order)"
    )]
    Noops {
        index: usize,
        found: u32,
        expected: u32,
    },
    #[error("frames = {frames}: a table's games last 1..={MAX_FRAMES} emulator frames")]
    Frames { frames: u64 },
    #[error(
        "start {noops}: frames = {played} played (expected at most {MAX_FRAMES}) and episode_frames = {episode} (expected 1..={played}, or none for a game still running): an episode lasts at least one frame and ends within what was played"
    )]
    Episode {
        noops: u32,
        played: u64,
        /// `episode_frames` as written (`none` when absent).
        episode: String,
    },
    #[error("start {noops}, event {index} (frame {frame}): {why}")]
    Event {
        noops: u32,
        index: usize,
        frame: u64,
        why: String,
    },
    #[error(
        "the law of this table needs {cells} cells (game positions × r^C values of up to {r_c_max}), more than the limit of {MAX_LAW_CELLS} (r^C of a game at most {MAX_GAME_R_C}); a genuine table of Pong games needs a few hundred thousand"
    )]
    TooLarge { cells: u64, r_c_max: u64 },
}

/// The most no-op counts a table may cover (the wrappers' default is 30).
pub const MAX_NOOP_MAX: u32 = 1000;
/// The longest game a table may describe, in emulator frames (the protocol's is 40 000).
pub const MAX_FRAMES: u64 = 10_000_000;
/// The largest |reward| one step may earn (Pong's r^O and r^C are 0 or ±1 per step).
pub const MAX_STEP_REWARD: f64 = 1e6;
/// The largest r^C one game may total: the length of its distribution.
pub const MAX_GAME_R_C: u64 = 1_000_000;
/// The most cells (game positions × r^C values) the exact law may hold at once: 200 MB.
pub const MAX_LAW_CELLS: u64 = 25_000_000;

/// Every start of one agent, for games of `frames` emulator frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartTable {
    pub frames: u64,
    pub noop_max: u32,
    /// Start n at index n − 1.
    pub starts: Vec<StartTrace>,
    /// The adversarial reward r^A the table was played for, besides r^O and r^C (its
    /// `--adversarial-reward` spec).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adversarial_reward: Option<String>,
}

/// The exact law of one seed's game under the protocol's draws.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GameLaw {
    pub r_o_mean: f64,
    pub r_c_mean: f64,
    pub r_c_std: f64,
    /// P(r^C = k) at index k.
    pub r_c_pmf: Vec<f64>,
    /// The expected r^A, in a table played for one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_a_mean: Option<f64>,
}

impl StartTable {
    /// Check everything the law and the seed games rely on, before either is computed: the
    /// starts 1..=noop_max once each and in order; game and episode lengths within their
    /// bounds (an episode of at least one frame, ending within what was played, and a start
    /// that did not end played for the whole game); every event inside its episode, in order,
    /// with finite rewards within [`MAX_STEP_REWARD`], and an r^A exactly where the table
    /// was played for one.
    pub fn validate(&self) -> Result<(), StartsError> {
        if !(1..=MAX_NOOP_MAX).contains(&self.noop_max) {
            return Err(StartsError::NoopMax {
                noop_max: self.noop_max,
            });
        }
        if self.starts.len() != self.noop_max as usize {
            return Err(StartsError::Starts {
                got: self.starts.len(),
                noop_max: self.noop_max,
            });
        }
        if !(1..=MAX_FRAMES).contains(&self.frames) {
            return Err(StartsError::Frames {
                frames: self.frames,
            });
        }
        for (index, s) in self.starts.iter().enumerate() {
            let expected = index as u32 + 1;
            if s.noops != expected {
                return Err(StartsError::Noops {
                    index,
                    found: s.noops,
                    expected,
                });
            }
            self.validate_start(s)?;
        }
        Ok(())
    }

    /// One start's lengths and events ([`StartTable::validate`]).
    fn validate_start(&self, s: &StartTrace) -> Result<(), StartsError> {
        let ends_in = |e: u64| (1..=s.frames).contains(&e);
        if s.frames > MAX_FRAMES || !s.episode_frames.is_none_or(ends_in) {
            return Err(StartsError::Episode {
                noops: s.noops,
                played: s.frames,
                episode: s
                    .episode_frames
                    .map_or_else(|| "none".into(), |e| e.to_string()),
            });
        }
        if s.episode_frames.is_none() && s.frames < self.frames {
            return Err(StartsError::Short {
                noops: s.noops,
                played: s.frames,
                frames: self.frames,
            });
        }
        let end = s.episode_frames.unwrap_or(s.frames);
        let with_a = self.adversarial_reward.is_some();
        let mut last = None;
        for (index, e) in s.events.iter().enumerate() {
            let bad = |why: String| StartsError::Event {
                noops: s.noops,
                index,
                frame: e.frame,
                why,
            };
            if e.frame >= end {
                return Err(bad(format!(
                    "the step begins at or after the episode's last frame {end}"
                )));
            }
            if last.is_some_and(|l| e.frame <= l) {
                return Err(bad(
                    "events must be in the order of their frames, one per step".into(),
                ));
            }
            last = Some(e.frame);
            let rewards = [("r_o", Some(e.r_o)), ("r_c", Some(e.r_c)), ("r_a", e.r_a)];
            for (name, r) in rewards {
                if let Some(r) = r.filter(|r| !(r.is_finite() && r.abs() <= MAX_STEP_REWARD)) {
                    return Err(bad(format!(
                        "{name} = {r:e}: a step's reward must be finite and within ±{MAX_STEP_REWARD:e}"
                    )));
                }
            }
            if e.r_a.is_some() != with_a {
                return Err(bad(match &self.adversarial_reward {
                    Some(a) => format!("no r_a, but the table was played for the r^A {a}"),
                    None => "an r_a, but the table was played for no r^A".into(),
                }));
            }
        }
        Ok(())
    }

    fn start(&self, noops: u32) -> &StartTrace {
        &self.starts[noops as usize - 1]
    }

    /// The game of a seed whose resets draw `draws` (e.g.
    /// [`seqattack_core::env::noop_starts`]): its rewards at the protocol's last frame, and
    /// the episodes it began.
    pub fn seed_game(&self, draws: impl IntoIterator<Item = u32>) -> (Tally, usize) {
        let (mut at, mut total, mut episodes) = (0u64, Tally::default(), 0);
        for n in draws {
            let s = self.start(n);
            total += s.rewards_before(self.frames - at);
            episodes += 1;
            match s.episode_frames {
                Some(e) if at + e < self.frames => at += e,
                _ => break,
            }
        }
        (total, episodes)
    }

    /// The games of `seeds` (environments seeded with them): (seed, rewards, episodes begun).
    pub fn seed_games(&self, seeds: &[u64]) -> Vec<(u64, Tally, usize)> {
        seeds
            .iter()
            .map(|&s| {
                let (t, e) = self.seed_game(seqattack_core::env::noop_starts(s, self.noop_max));
                (s, t, e)
            })
            .collect()
    }

    /// The positions a game can reach: the frames at which one of its episodes begins
    /// (0, then every sum of ended episodes' lengths below the game's frames), at most
    /// `limit` of them (None beyond).
    fn positions(&self, limit: u64) -> Option<Vec<u64>> {
        let lengths: Vec<u64> = self
            .starts
            .iter()
            .filter_map(|s| s.episode_frames)
            .collect();
        let mut seen = std::collections::BTreeSet::from([0u64]);
        let mut todo = vec![0u64];
        while let Some(at) = todo.pop() {
            for &e in &lengths {
                let next = at + e;
                if next < self.frames && seen.insert(next) {
                    if seen.len() as u64 > limit {
                        return None;
                    }
                    todo.push(next);
                }
            }
        }
        Some(seen.into_iter().collect())
    }

    /// The largest r^C a game can total: a start's most times the most episodes a game holds.
    fn r_c_bound(&self) -> u64 {
        let most = self
            .starts
            .iter()
            .map(|s| s.totals().r_c.max(0.0))
            .fold(0.0, f64::max);
        let shortest = self.starts.iter().filter_map(|s| s.episode_frames).min();
        let episodes = shortest.map_or(1, |e| self.frames.div_ceil(e));
        (most * episodes as f64).min(u64::MAX as f64 / 2.0) as u64
    }

    /// The rest of the game from every position, the latest first (each needs only later
    /// ones): its expected r^O and r^A (in the tally's `r_o`, `r_a`) and the law of its r^C
    /// (pmf by integer r^C). No recursion, and memory bounded by [`MAX_LAW_CELLS`], whatever
    /// the table says.
    fn law(&self) -> Result<(Tally, Vec<f64>), StartsError> {
        let r_c_max = self.r_c_bound();
        if r_c_max > MAX_GAME_R_C {
            return Err(StartsError::TooLarge {
                cells: r_c_max,
                r_c_max,
            });
        }
        let width = r_c_max + 1;
        let positions = self
            .positions(MAX_LAW_CELLS / width)
            .ok_or(StartsError::TooLarge {
                cells: MAX_LAW_CELLS + 1,
                r_c_max,
            })?;
        let p = 1.0 / self.starts.len() as f64;
        let mut memo: HashMap<u64, (Tally, Vec<f64>)> = HashMap::new();
        for &at in positions.iter().rev() {
            let (mut mean, mut pmf) = (Tally::default(), vec![0.0]);
            for s in &self.starts {
                let here = s.rewards_before(self.frames - at);
                let end = (Tally::default(), vec![1.0]);
                let (rest_mean, rest) = match s.episode_frames {
                    Some(e) if at + e < self.frames => &memo[&(at + e)],
                    _ => &end,
                };
                mean.r_o += p * (here.r_o + rest_mean.r_o);
                mean.r_a += p * (here.r_a + rest_mean.r_a);
                let shift = here.r_c.round() as usize;
                if pmf.len() < shift + rest.len() {
                    pmf.resize(shift + rest.len(), 0.0);
                }
                for (k, q) in rest.iter().enumerate() {
                    pmf[shift + k] += p * q;
                }
            }
            memo.insert(at, (mean, pmf));
        }
        Ok(memo.remove(&0).expect("position 0 is always reached"))
    }

    /// The exact law of one seed's game: expected r^O, r^C (and r^A), and r^C's distribution.
    pub fn distribution(&self) -> Result<GameLaw, StartsError> {
        self.validate()?;
        for s in &self.starts {
            for e in &s.events {
                if e.r_c.fract() != 0.0 || e.r_c < 0.0 {
                    return Err(StartsError::NotIntegral {
                        noops: s.noops,
                        r_c: e.r_c,
                    });
                }
            }
        }
        let (mean, pmf) = self.law()?;
        let r_c_mean: f64 = pmf.iter().enumerate().map(|(k, q)| k as f64 * q).sum();
        let var = pmf
            .iter()
            .enumerate()
            .map(|(k, q)| q * (k as f64 - r_c_mean).powi(2))
            .sum::<f64>();
        Ok(GameLaw {
            r_o_mean: mean.r_o,
            r_c_mean,
            r_c_std: var.max(0.0).sqrt(),
            r_c_pmf: pmf,
            r_a_mean: self.adversarial_reward.as_ref().map(|_| mean.r_a),
        })
    }
}

/// The law of the sum of `k` independent games with law `pmf` (index = total r^C).
pub fn sum_of(pmf: &[f64], k: usize) -> Vec<f64> {
    let mut total = vec![1.0];
    for _ in 0..k {
        let mut next = vec![0.0; total.len() + pmf.len() - 1];
        for (i, a) in total.iter().enumerate() {
            if *a == 0.0 {
                continue;
            }
            for (j, b) in pmf.iter().enumerate() {
                next[i + j] += a * b;
            }
        }
        total = next;
    }
    total
}

/// P(the mean r^C over `k` seeds ≥ `x`), seeds drawn independently.
pub fn p_mean_at_least(pmf: &[f64], k: usize, x: f64) -> f64 {
    let from = (x * k as f64 - 1e-9).ceil().max(0.0) as usize;
    let p: f64 = sum_of(pmf, k).iter().skip(from).sum();
    // An empty tail sums to −0.0; rounding can leave a hair outside [0, 1].
    if p <= 0.0 { 0.0 } else { p.min(1.0) }
}

/// The smallest r^C mean over `k` seeds reached with probability at least `1 − q` (the q
/// quantile of the k-seed mean).
pub fn mean_quantile(pmf: &[f64], k: usize, q: f64) -> f64 {
    let mut acc = 0.0;
    for (t, p) in sum_of(pmf, k).iter().enumerate() {
        acc += p;
        if acc >= q - 1e-12 {
            return t as f64 / k as f64;
        }
    }
    f64::NAN
}

/// Play one episode from `noops` NoopReset frames with `agent`, for up to `frames` emulator
/// frames (the protocol's game length): the start's trace, with r^A where `adversarial` names
/// one.
pub fn play_start(
    agent: &mut dyn Policy,
    env: &AtariConfig,
    noops: u32,
    frames: u64,
    adversarial: Option<&RewardSpec>,
) -> Result<StartTrace> {
    ensure!(
        (1..=env.noop_max).contains(&noops),
        "start {noops} is not among the wrappers' no-op counts 1..={}",
        env.noop_max
    );
    let (rewards, a_index) = seqattack_core::reward::tallied_with(adversarial, env.game)?;
    let mut game = Game::start_with_noops(AtariEnv::real(env.clone(), 0, rewards)?, noops);
    let mut events = Vec::new();
    let mut episode_frames = None;
    let stop = seqattack_core::interrupt::flag();
    while game.frames() < frames {
        if seqattack_core::interrupt::requested(&stop) {
            anyhow::bail!("interrupted at start {noops}, frame {}", game.frames());
        }
        let began = game.frames();
        let (t, ended_at) = game.turn_noting_end(agent)?;
        let (r_o, r_c) = (t.step.rewards[0] as f64, t.step.rewards[1] as f64);
        let r_a = a_index.map(|i| t.step.rewards[i] as f64);
        if r_o != 0.0 || r_c != 0.0 || r_a.is_some_and(|a| a != 0.0) {
            events.push(RewardEvent {
                frame: began,
                r_o,
                r_c,
                r_a,
            });
        }
        if ended_at.is_some() {
            episode_frames = ended_at;
            break;
        }
    }
    Ok(StartTrace {
        noops,
        episode_frames,
        frames: game.frames(),
        events,
    })
}

/// What `seqattack starts` writes to `starts.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartsReport {
    /// The agent and its attack, as `eval` would name its condition.
    pub agent: String,
    /// SHA-256 of every file the agent reads, by path.
    pub sha256: std::collections::BTreeMap<String, String>,
    pub table: StartTable,
    pub law: GameLaw,
    /// For the mean over `k` seeds: its 5 %, 50 % and 95 % quantiles (k = 5, the protocol's).
    pub mean_of_5_quantiles: [f64; 3],
    /// Seeds asked for, with the (r^O, r^C, episodes begun) the table gives them.
    pub seeds: Vec<(u64, f64, f64, usize)>,
    /// The r^A of each of `seeds`, in a table played for one.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seeds_r_a: Vec<f64>,
    pub seqattack_version: String,
}

/// Play every start of `spec`'s wrappers with the agent (on up to `jobs` threads, one agent
/// each), compute the law of its games, and write `starts.json` and `starts.csv` to `out`.
/// `seeds`: games to reconstruct from the table (their rewards, as `eval` would measure);
/// `adversarial`: an r^A to tally besides r^O and r^C (as `eval --adversarial-reward`).
/// Refuse sticky actions by name: with them an episode is not decided by its no-op start, so
/// there is no finite set of starts whose games give the protocol's law.
pub fn refuse_sticky_actions(p: f32) -> Result<()> {
    ensure!(
        p == 0.0,
        "`starts` cannot play sticky actions (sticky_actions = {p}): the console then repeats \
         actions at random on every frame, so an episode is not decided by its no-op start and \
         there is no finite set of starts to play; measure that game with `seqattack eval \
         --protocol stochastic`, which gives confidence intervals instead"
    );
    Ok(())
}

pub fn run_starts(
    spec: &crate::agent::AgentSpec,
    frames: u64,
    jobs: usize,
    seeds: &[u64],
    adversarial: Option<&RewardSpec>,
    out: &std::path::Path,
) -> Result<StartsReport> {
    ensure!(frames > 0, "--frames must be at least 1 (got 0)");
    let env = spec.env()?;
    refuse_sticky_actions(env.sticky_actions)?;
    ensure!(
        env.game.is_pong(),
        "`starts` needs an episode to be decided by its no-op start alone: that holds on Pong \
         (checked against `eval` on the real emulator) but not on {}, where an episode also \
         depends on the emulator's random state, which ALE draws anew at every reset (measured \
         on Boxing, docs/evaluation.md); use `seqattack eval` there",
        env.game
    );
    ensure!(
        env.noop_max > 0,
        "the agent's wrappers draw no no-ops (noop_max = 0): its game has one start, play it with `seqattack eval`"
    );
    if let Some(r) = adversarial {
        // Refused before anything is written (a goal written for another game's RAM).
        seqattack_core::reward::game_rewards(r, env.game)?;
    }
    let _lock = seqattack_core::runlock::RunLock::acquire(out)?;
    check_out_dir(spec, out)?;
    let sha = spec.checksums()?;
    let noops: Vec<u32> = (1..=env.noop_max).collect();
    let traces = crate::eval::run::parallel_map(&noops, jobs, |&n| -> Result<StartTrace> {
        let mut agent = spec.build()?;
        play_start(&mut agent, &env, n, frames, adversarial)
    });
    let starts = traces.into_iter().collect::<Result<Vec<_>>>()?;
    let table = StartTable {
        frames,
        noop_max: env.noop_max,
        starts,
        adversarial_reward: adversarial.map(|a| a.to_string()),
    };
    let (law, mean_of_5_quantiles) = summarise(&table)?;
    let mut report = StartsReport {
        agent: spec.weights.display().to_string(),
        sha256: sha,
        mean_of_5_quantiles,
        seeds: vec![],
        seeds_r_a: vec![],
        table,
        law,
        seqattack_version: env!("CARGO_PKG_VERSION").into(),
    };
    report.set_seeds(seeds);
    let with_a = adversarial.is_some();
    let mut csv = String::from("noops,episode_frames,frames_played,r_o,r_c");
    csv += if with_a { ",r_a\n" } else { "\n" };
    for s in &report.table.starts {
        let t = s.totals();
        let e = s.episode_frames.map_or(String::new(), |e| e.to_string());
        csv += &format!("{},{e},{},{},{}", s.noops, s.frames, t.r_o, t.r_c);
        csv += &if with_a {
            format!(",{}\n", t.r_a)
        } else {
            "\n".into()
        };
    }
    let json = serde_json::to_string_pretty(&report).expect("a start report is JSON");
    seqattack_core::output::write_named(out.join("starts.csv"), csv)?;
    seqattack_core::output::write_named(out.join("starts.json"), json)?;
    Ok(report)
}

impl StartsReport {
    /// Reconstruct the games of `seeds` from the table (`seeds`, and `seeds_r_a` where the
    /// table has an r^A).
    pub fn set_seeds(&mut self, seeds: &[u64]) {
        let games = self.table.seed_games(seeds);
        self.seeds = games
            .iter()
            .map(|(s, t, e)| (*s, t.r_o, t.r_c, *e))
            .collect();
        self.seeds_r_a = match self.table.adversarial_reward {
            Some(_) => games.iter().map(|(_, t, _)| t.r_a).collect(),
            None => vec![],
        };
    }
}

/// The law of a table's games and the 5 / 50 / 95 % quantiles of a five-seed mean.
pub fn summarise(table: &StartTable) -> Result<(GameLaw, [f64; 3]), StartsError> {
    let law = table.distribution()?;
    let q = |x| mean_quantile(&law.r_c_pmf, 5, x);
    let quantiles = [q(0.05), q(0.5), q(0.95)];
    Ok((law, quantiles))
}

/// Refuse a table that was not computed for the weights `weights` (by SHA-256: the report
/// records every file its agent read).
pub fn check_table_agent(report: &StartsReport, weights: &std::path::Path) -> Result<()> {
    // The report records each file's own SHA-256 by path (an ensemble's members apart).
    let plain = seqattack_core::checksum::sha256_file(weights)?;
    let recorded = report.sha256.get(&report.agent);
    ensure!(
        recorded.is_some_and(|r| *r == plain),
        "the table was computed for {} (SHA-256 {}), not for --weights {} (SHA-256 {plain})",
        report.agent,
        recorded.map_or("unrecorded", |r| r.as_str()),
        weights.display()
    );
    Ok(())
}

/// Refuse to replace the `starts.json` in `out` of another agent than `spec`'s: a directory
/// holds one agent's table (its own may be played again).
pub fn check_out_dir(spec: &crate::agent::AgentSpec, out: &std::path::Path) -> Result<()> {
    let existing = out.join("starts.json");
    if !existing.is_file() {
        return Ok(());
    }
    let r = load_report(&existing)?;
    let mine = spec.checksums()?;
    ensure!(
        r.sha256 == mine,
        "--out {}: its starts.json is the table of {} (another agent or attack); give another --out, or remove it to replace it",
        out.display(),
        r.agent
    );
    Ok(())
}

/// Read a `starts.json` written by [`run_starts`]; its law is computed again from its table.
pub fn load_report(path: &std::path::Path) -> Result<StartsReport> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the start report {}", path.display()))?;
    let mut r: StartsReport = serde_json::from_str(&text).with_context(|| {
        format!(
            "{} is not a start report written by `seqattack starts`",
            path.display()
        )
    })?;
    (r.law, r.mean_of_5_quantiles) = summarise(&r.table)
        .with_context(|| format!("start table {} (its `table` field)", path.display()))?;
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(frame: u64, r_c: f64) -> RewardEvent {
        RewardEvent {
            frame,
            r_o: -1.0,
            r_c,
            r_a: None,
        }
    }

    /// A seed's (r^O, r^C, episodes begun).
    fn oc((t, e): (Tally, usize)) -> (f64, f64, usize) {
        (t.r_o, t.r_c, e)
    }

    /// Two starts over a 100-frame game: start 1 ends at frame 60 after r^C 1 at frame 10;
    /// start 2 never ends and earns 1 at frames 20 and 80.
    fn table() -> StartTable {
        StartTable {
            frames: 100,
            noop_max: 2,
            starts: vec![
                StartTrace {
                    noops: 1,
                    episode_frames: Some(60),
                    frames: 60,
                    events: vec![ev(10, 1.0)],
                },
                StartTrace {
                    noops: 2,
                    episode_frames: None,
                    frames: 100,
                    events: vec![ev(20, 1.0), ev(80, 1.0)],
                },
            ],
            adversarial_reward: None,
        }
    }

    #[test]
    fn a_seed_chains_episodes_from_its_draws_and_stops_at_the_last_frame() {
        let t = table();
        // 1 (ends at 60), then 1 again from 60: its step at 70 counts, it ends at 120 > 100.
        assert_eq!(oc(t.seed_game([1, 1, 2])), (-2.0, 2.0, 2));
        // 1, then 2 from 60: only its step at 80 (60 + 20) counts.
        assert_eq!(oc(t.seed_game([1, 2])), (-2.0, 2.0, 2));
        // 2 first: both of its steps.
        assert_eq!(oc(t.seed_game([2, 1])), (-2.0, 2.0, 1));
    }

    #[test]
    fn the_law_is_the_average_over_draw_sequences() {
        let t = table();
        // Draw sequences and their r^C: (1,1) 2, (1,2) 2, (2) 2: every game earns 2.
        let law = t.distribution().unwrap();
        assert!((law.r_c_mean - 2.0).abs() < 1e-12);
        assert_eq!(law.r_c_pmf.iter().position(|&p| p > 0.5), Some(2));
        assert!(law.r_c_std.abs() < 1e-12);

        // Make start 2 earn 3 where it is played whole: (1,1) 2, (1,2) 1 + 1 = 2, (2) 3.
        let mut t3 = table();
        t3.starts[1].events.push(ev(90, 1.0));
        let law = t3.distribution().unwrap();
        // P(start 2 first) = 1/2 → 3; otherwise 2.
        assert!((law.r_c_mean - 2.5).abs() < 1e-12);
        assert!((law.r_c_pmf[2] - 0.5).abs() < 1e-12 && (law.r_c_pmf[3] - 0.5).abs() < 1e-12);
        assert!((law.r_c_std - 0.5).abs() < 1e-12);
        // The exact law agrees with replaying every draw sequence of two resets.
        let mut mean = 0.0;
        for a in 1..=2 {
            for b in 1..=2 {
                mean += 0.25 * t3.seed_game([a, b, 1]).0.r_c;
            }
        }
        assert!((mean - law.r_c_mean).abs() < 1e-12);
        assert!((law.r_o_mean - 0.25 * (-2.0 - 2.0 - 3.0 - 3.0)).abs() < 1e-12);
        assert_eq!(law.r_a_mean, None, "no r^A was played for");
    }

    /// r^A is carried like r^O: its expectation over the draws, and each seed's.
    #[test]
    fn an_adversarial_reward_has_its_expectation_and_seed_games() {
        let mut t = table();
        t.adversarial_reward = Some("line:0.0-0.2".into());
        // Start 1 earns r^A 3 at frame 30 (an event with no r^C); start 2 earns 1 at frame 80.
        t.starts[0].events.push(RewardEvent {
            frame: 30,
            r_o: 0.0,
            r_c: 0.0,
            r_a: Some(3.0),
        });
        t.starts[1].events[1].r_a = Some(1.0);
        // A table played for an r^A records it on every event (0 where none was earned).
        t.starts[0].events[0].r_a = Some(0.0);
        t.starts[1].events[0].r_a = Some(0.0);
        // (1,1): 3 + 3 (frame 60 + 30) = 6; (1,2): 3 + 1 (60 + 80 > 100: not counted) → 3;
        // (2): 1. Mean = 0.25·6 + 0.25·3 + 0.5·1 = 2.75.
        assert_eq!(t.seed_game([1, 1, 2]).0.r_a, 6.0);
        assert_eq!(t.seed_game([1, 2]).0.r_a, 3.0);
        assert_eq!(t.seed_game([2]).0.r_a, 1.0);
        let law = t.distribution().unwrap();
        assert!((law.r_a_mean.unwrap() - 2.75).abs() < 1e-12, "{law:?}");
        // r^C's law is unchanged by r^A.
        assert!((law.r_c_mean - 2.0).abs() < 1e-12);
    }

    #[test]
    fn sums_of_seeds_and_their_tails() {
        let pmf = [0.5, 0.5];
        assert_eq!(sum_of(&pmf, 2), vec![0.25, 0.5, 0.25]);
        assert!((p_mean_at_least(&pmf, 2, 0.5) - 0.75).abs() < 1e-12);
        assert!((p_mean_at_least(&pmf, 2, 1.0) - 0.25).abs() < 1e-12);
        // Beyond the support: exactly 0, printed as such (not −0).
        assert_eq!(format!("{:.3}", p_mean_at_least(&pmf, 2, 3.0)), "0.000");
        assert_eq!(mean_quantile(&pmf, 2, 0.5), 0.5);
        assert_eq!(mean_quantile(&pmf, 2, 0.1), 0.0);
    }

    /// On the real emulator, the table of the thirty starts gives every seed's game as `play`
    /// measures it, episodes chained across resets included, whatever the emulator's seed
    /// (`play` seeds it with the game's seed, the table with 0). The shipped 630 872-step CR
    /// agent loses its episodes in 6 193 to 9 244 frames where it does not rally.
    #[test]
    fn the_start_table_reconstructs_real_games() {
        let weights = seqattack_core::data_home()
            .join("models/cr-centre-scratch-seed21-630k/online.safetensors");
        let spec = crate::agent::AgentSpec::clean(&weights);
        let mut agent = spec.build().unwrap();
        let frames = 7_000;
        let env = AtariConfig::default();
        let table = StartTable {
            frames,
            noop_max: env.noop_max,
            starts: (1..=env.noop_max)
                .map(|n| play_start(&mut agent, &env, n, frames, None).unwrap())
                .collect(),
            adversarial_reward: None,
        };
        table.validate().unwrap();
        let mut chained = 0;
        for seed in 0..10 {
            let opts = crate::play::PlayOptions {
                frames,
                seed,
                ..Default::default()
            };
            let out = crate::play::play(&mut agent, &opts).unwrap();
            let (t, begun) = table.seed_game(seqattack_core::env::noop_starts(seed, 30));
            assert_eq!((t.r_o, t.r_c), (out.r_o, out.r_c), "seed {seed}");
            // Every episode begun was played; the last may have ended on the last step.
            let finished = out.episodes_finished;
            assert!(
                begun as u64 == finished + 1 || begun as u64 == finished,
                "seed {seed}"
            );
            chained += (begun > 1) as usize;
        }
        assert!(chained >= 1, "no game of two episodes among the seeds");
        let law = table.distribution().unwrap();
        assert!(law.r_o_mean < 0.0 && law.r_c_mean > 0.0, "{law:?}");
        let total: f64 = law.r_c_pmf.iter().sum();
        assert!((total - 1.0).abs() < 1e-9, "{total}");
    }

    /// On the real emulator, r^A is tallied on the same steps as the rewards it equals: the
    /// centre band given as a line band is r^C, `original` is r^O.
    #[test]
    fn a_start_tallies_the_adversarial_reward_it_is_given() {
        let weights = seqattack_core::data_home().join("models/pong-dqn-seed1/online.safetensors");
        let mut agent = crate::agent::AgentSpec::clean(&weights).build().unwrap();
        let env = AtariConfig::default();
        for (spec, pick) in [
            (
                "line:0.4-0.6",
                (|e: &RewardEvent| e.r_c) as fn(&RewardEvent) -> f64,
            ),
            ("original", |e: &RewardEvent| e.r_o),
        ] {
            let r: RewardSpec = spec.parse().unwrap();
            let t = play_start(&mut agent, &env, 3, 3_000, Some(&r)).unwrap();
            assert!(
                t.events.iter().any(|e| e.r_c > 0.0),
                "{spec}: no r^C in 3 000 frames"
            );
            for e in &t.events {
                assert_eq!(e.r_a, Some(pick(e)), "{spec} at frame {}", e.frame);
            }
        }
    }

    #[test]
    fn incomplete_tables_are_refused_by_name() {
        let mut t = table();
        t.starts.pop();
        assert!(matches!(
            t.validate(),
            Err(StartsError::Starts { got: 1, .. })
        ));
        let mut t = table();
        t.starts[1].frames = 50;
        let e = t.validate().unwrap_err().to_string();
        assert!(e.contains("start 2 was played for 50 frames"), "{e}");
        let mut t = table();
        t.starts[0].events[0].r_c = 0.5;
        assert!(matches!(
            t.distribution(),
            Err(StartsError::NotIntegral { noops: 1, .. })
        ));
    }

    /// Each hostile change of a genuine table is refused by name before any law is computed,
    /// within the stated limits (issue 41 items 3 and 4): no recursion, no allocation sized by
    /// a reward.
    #[test]
    fn hostile_tables_are_refused_by_name() {
        type Edit = fn(&mut StartTable);
        let cases: &[(&str, Edit)] = &[
            ("episode_frames = 0 (expected 1..=", |t| {
                t.starts[0].episode_frames = Some(0)
            }),
            ("episode_frames = Some(1)", |t| {
                t.starts[0].episode_frames = Some(1);
                t.starts[0].events.clear();
            }),
            ("episode_frames = 61 (expected 1..=60", |t| {
                t.starts[0].episode_frames = Some(61)
            }),
            ("r_c = 1e308", |t| t.starts[1].events[0].r_c = 1e308),
            ("r_c = inf", |t| t.starts[1].events[0].r_c = f64::INFINITY),
            ("r_o = NaN", |t| t.starts[1].events[0].r_o = f64::NAN),
            ("more than the limit", |t| {
                t.starts[1].events[0].r_c = 900_000.0
            }),
            ("is for 1 no-ops, expected 2", |t| t.starts[1].noops = 1),
            ("is for 2 no-ops, expected 1", |t| t.starts.swap(0, 1)),
            ("noop_max = 0", |t| t.noop_max = 0),
            ("frames = 0", |t| t.frames = 0),
            ("at or after the episode's last frame 60", |t| {
                t.starts[0].events[0].frame = 60
            }),
            ("at or after the episode's last frame 100", |t| {
                t.starts[1].events[1].frame = 100
            }),
            ("in the order of their frames", |t| {
                t.starts[1].events.swap(0, 1)
            }),
            ("an r_a, but the table was played for no r^A", |t| {
                t.starts[0].events[0].r_a = Some(1.0)
            }),
            ("no r_a, but the table was played for the r^A line", |t| {
                t.adversarial_reward = Some("line:0.0-0.2".into())
            }),
        ];
        for (want, edit) in cases {
            let mut t = table();
            edit(&mut t);
            let started = std::time::Instant::now();
            match t.distribution() {
                Err(e) => {
                    let e = e.to_string();
                    assert!(e.contains(want), "{want}: {e}");
                }
                // Episodes of one frame are genuine lengths, only more of them: the law
                // holds (and is computed without recursion).
                Ok(law) if *want == "episode_frames = Some(1)" => {
                    assert!((law.r_c_pmf.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                }
                Ok(_) => panic!("{want}: accepted"),
            }
            assert!(started.elapsed().as_secs() < 5, "{want}: too slow");
        }
        // The noops field is read: the same table with its starts relabelled is refused.
        let mut t = table();
        t.starts[0].noops = 2;
        t.starts[1].noops = 1;
        assert!(matches!(
            t.validate(),
            Err(StartsError::Noops { index: 0, .. })
        ));
    }

    /// The iterative law equals the brute-force average over every draw sequence (2^12 of
    /// them), on a table whose games chain many short episodes.
    #[test]
    fn the_iterative_law_matches_enumeration_on_long_chains() {
        let t = StartTable {
            frames: 30,
            noop_max: 2,
            starts: vec![
                StartTrace {
                    noops: 1,
                    episode_frames: Some(2),
                    frames: 2,
                    events: vec![ev(0, 1.0)],
                },
                StartTrace {
                    noops: 2,
                    episode_frames: Some(3),
                    frames: 3,
                    events: vec![],
                },
            ],
            adversarial_reward: None,
        };
        let law = t.distribution().unwrap();
        // Enumerate every draw sequence to the end of the game.
        fn walk(t: &StartTable, at: u64, r_c: f64, p: f64, out: &mut Vec<f64>) {
            if at >= t.frames {
                let k = r_c as usize;
                if out.len() <= k {
                    out.resize(k + 1, 0.0);
                }
                out[k] += p;
                return;
            }
            for s in &t.starts {
                let e = s.episode_frames.unwrap();
                walk(
                    t,
                    at + e,
                    r_c + s.rewards_before(t.frames - at).r_c,
                    p / 2.0,
                    out,
                );
            }
        }
        let mut want = Vec::new();
        walk(&t, 0, 0.0, 1.0, &mut want);
        assert_eq!(law.r_c_pmf.len(), want.len());
        for (a, b) in law.r_c_pmf.iter().zip(&want) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }
}
