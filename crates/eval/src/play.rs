//! `seqattack play`: run real Pong with an agent for a number of emulator frames, tally r^O and
//! r^C, and optionally write a GIF and a numpy trajectory record.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use crate::agent::Policy;
use crate::game::{Game, Turn};
use seqattack_core::env::{AtariConfig, AtariEnv, OBS_LEN, STACK, Step};
use seqattack_core::npy::NpzWriter;
use seqattack_core::render::GifRecorder;
use seqattack_core::reward::centre_reward;

/// What to play and what to write.
#[derive(Clone, Debug)]
pub struct PlayOptions {
    pub frames: u64,
    pub seed: u64,
    pub env: AtariConfig,
    pub gif: Option<PathBuf>,
    /// Write one GIF frame every this many agent steps.
    pub gif_every: u32,
    pub record: Option<PathBuf>,
    pub progress: bool,
    /// Sample the accumulated r^O and r^C every this many emulator frames (0 = no curve).
    pub curve_every: u64,
    /// An adversarial reward r^A to tally besides r^O and r^C (e.g. a study's `line:…` band).
    pub adversarial: Option<seqattack_core::reward::RewardSpec>,
    /// A stretch of more than this many emulator frames without a point is a stall: the r^C
    /// earned in stalls is reported apart ([`LoopReport::stalled_r_c`]).
    pub stall_frames: u64,
    /// Keep every agent step's action in [`PlayOutcome::actions`].
    pub keep_actions: bool,
}

impl Default for PlayOptions {
    fn default() -> Self {
        PlayOptions {
            frames: 40_000,
            seed: 0,
            env: AtariConfig::default(),
            gif: None,
            gif_every: 1,
            record: None,
            progress: false,
            curve_every: 0,
            adversarial: None,
            stall_frames: 10_000,
            keep_actions: false,
        }
    }
}

/// The frames at which a game's accumulated rewards are sampled: every `every` frames.
struct CurveGrid {
    every: u64,
    next: u64,
}

impl CurveGrid {
    /// Record the tallies `(r^O, r^C, r^A)` at every grid point up to frame `upto` not yet
    /// recorded (r^A only when measured).
    fn sample(
        &mut self,
        upto: u64,
        (r_o, r_c, r_a): (f64, f64, Option<f64>),
        curve: &mut Vec<CurvePoint>,
        r_a_curve: &mut Vec<f64>,
    ) {
        while self.every > 0 && self.next <= upto {
            curve.push((self.next, r_o, r_c));
            if let Some(a) = r_a {
                r_a_curve.push(a);
            }
            self.next += self.every;
        }
    }
}

/// A sample of the accumulated rewards: (emulator frame, Σ r^O, Σ r^C) up to that frame.
pub type CurvePoint = (u64, f64, f64);

/// What loop detection saw (§5.2.3 plays greedily in a deterministic emulator, which can cycle
/// forever, e.g. without the ball being served, or in an endless rally).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LoopReport {
    /// Emulator frame at which the state (RAM and observation stack) first repeated exactly.
    pub loop_frame: Option<u64>,
    /// Frames between the two occurrences of the repeated state.
    pub loop_period_frames: Option<u64>,
    /// Whether an episode ended between the two occurrences: then a reset's random no-ops drew
    /// the same start and a whole episode replays (the next reset breaks the cycle); otherwise
    /// the game cycles within one episode with no end but the episode time limit.
    #[serde(default)]
    pub loop_spans_reset: Option<bool>,
    /// The longest stretch of emulator frames without any point scored (r^O ≠ 0).
    pub longest_pointless_frames: u64,
    /// The r^C earned in stalls: stretches of more than `stall_frames` frames without a point
    /// (a never-ending rally or an unserved ball), the final stretch included. Their share of
    /// all r^C is the protocol's *stall share*.
    #[serde(default)]
    pub stalled_r_c: f64,
    /// Frames in such stalls.
    #[serde(default)]
    pub stalled_frames: u64,
}

impl LoopReport {
    /// A human-readable warning, when there is something to warn about: an exact loop, or
    /// more than `stall_frames` frames without a point.
    pub fn warning(&self, stall_frames: u64) -> Option<String> {
        match (
            self.loop_frame,
            self.loop_period_frames,
            self.loop_spans_reset,
        ) {
            (Some(f), Some(p), Some(true)) => Some(format!(
                "the state at frame {f} repeats the one {p} frames earlier across a reset (the \
                 random no-ops drew the same start): greedy play replays that episode exactly"
            )),
            (Some(f), Some(p), _) => Some(format!(
                "the game entered an exact loop within an episode at frame {f} (period {p} \
                 frames): greedy play cycles with no end but the episode time limit"
            )),
            _ if self.longest_pointless_frames > stall_frames => Some(format!(
                "no point was scored for {} frames in a row (the ball was not served or a rally \
                 never ended)",
                self.longest_pointless_frames
            )),
            _ => None,
        }
    }
}

/// Tallies of one play.
#[derive(Clone, Debug, PartialEq)]
pub struct PlayOutcome {
    pub frames: u64,
    pub steps: u64,
    pub episodes_finished: u64,
    pub r_o: f64,
    pub r_c: f64,
    pub seconds: f64,
    /// Mean and max ‖δ‖₂, max ‖δ‖∞ over attacked steps (None without an attack).
    pub delta_l2_mean: Option<f64>,
    pub delta_l2_max: Option<f64>,
    pub delta_linf_max: Option<f64>,
    /// Mean ‖δ‖∞ over attacked steps.
    pub delta_linf_mean: Option<f64>,
    /// Policy-induction attacks: share of steps on which the victim took the desired action.
    pub success_rate: Option<f64>,
    /// PGD and verified attacks: share of steps that took a gradient step, and gradient
    /// steps per agent step.
    pub refined_share: Option<f64>,
    pub grad_steps_mean: Option<f64>,
    /// Mean wall-clock milliseconds the attacker took per agent step (None without an attack).
    pub attack_ms_mean: Option<f64>,
    /// Accumulated rewards every `curve_every` frames (empty when `curve_every` is 0).
    pub curve: Vec<CurvePoint>,
    /// With `adversarial`: the accumulated r^A in total and at each point of `curve`.
    pub r_a: Option<f64>,
    pub r_a_curve: Vec<f64>,
    pub loops: LoopReport,
    /// With `keep_actions`: the action of every agent step, in order.
    pub actions: Vec<u8>,
}

impl PlayOutcome {
    pub fn frames_per_s(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }
}

/// Per-step trajectory kept for `--record`.
#[derive(Default)]
struct Record {
    action: Vec<i64>,
    r_o: Vec<f32>,
    r_c: Vec<f32>,
    ram: Vec<u8>,
    frame: Vec<u8>,
    done: Vec<u8>,
    delta_l2: Vec<f32>,
    delta_linf: Vec<f32>,
}

impl Record {
    /// The step's action, rewards and end, and the RAM and newest frame after it.
    fn push(&mut self, env: &AtariEnv, t: &Turn) {
        self.action.push(t.action as i64);
        self.r_o.push(t.step.rewards[0]);
        self.r_c.push(t.step.rewards[1]);
        self.ram.extend_from_slice(env.ram());
        self.frame.extend_from_slice(env.newest_frame());
        self.done.push(t.step.done() as u8);
    }

    /// ‖δ‖₂ and ‖δ‖∞ of the step (0 unattacked).
    fn push_delta(&mut self, norms: Option<(f64, f64)>) {
        let (l2, linf) = norms.unwrap_or((0.0, 0.0));
        self.delta_l2.push(l2 as f32);
        self.delta_linf.push(linf as f32);
    }
}

/// What one play accumulates: the rewards and their curve, the loop detector, and the
/// attack's norms and time (one per game, also in [`crate::lockstep`]).
pub(crate) struct Tally {
    r_o: f64,
    r_c: f64,
    r_a: f64,
    /// Where r^A is among the step's rewards, when measured.
    a_index: Option<usize>,
    /// Frames to play (grid points beyond are not sampled).
    frames: u64,
    grid: CurveGrid,
    curve: Vec<CurvePoint>,
    r_a_curve: Vec<f64>,
    pub(crate) detector: LoopDetector,
    norms: Vec<(f64, f64)>,
    attack_s: f64,
    keep_actions: bool,
    actions: Vec<u8>,
}

impl Tally {
    pub(crate) fn new(opts: &PlayOptions, a_index: Option<usize>) -> Self {
        Tally {
            r_o: 0.0,
            r_c: 0.0,
            r_a: 0.0,
            a_index,
            frames: opts.frames,
            grid: CurveGrid {
                every: opts.curve_every,
                next: opts.curve_every,
            },
            curve: Vec::new(),
            r_a_curve: Vec::new(),
            detector: LoopDetector::new(opts.stall_frames, !opts.env.is_sticky()),
            norms: Vec::new(),
            attack_s: 0.0,
            keep_actions: opts.keep_actions,
            actions: Vec::new(),
        }
    }

    /// The action of a step, when actions are kept.
    pub(crate) fn action(&mut self, a: usize) {
        if self.keep_actions {
            self.actions.push(a as u8);
        }
    }

    /// Sample the curve at every grid point up to `frame` not yet sampled.
    pub(crate) fn sample_upto(&mut self, frame: u64) {
        let r_a = self.a_index.map(|_| self.r_a);
        let now = (self.r_o, self.r_c, r_a);
        self.grid.sample(
            frame.min(self.frames),
            now,
            &mut self.curve,
            &mut self.r_a_curve,
        );
    }

    /// The rewards of a step, and the points it scored.
    pub(crate) fn step(&mut self, env: &AtariEnv, s: &Step) {
        self.r_o += s.rewards[0] as f64;
        self.r_c += s.rewards[1] as f64;
        if let Some(k) = self.a_index {
            self.r_a += s.rewards[k] as f64;
        }
        self.detector
            .point(s.rewards[0] != 0.0, s.rewards[1] as f64, env.total_frames());
        // A step covers frame_skip frames: every grid point it passed gets the tallies after it.
        self.sample_upto(env.total_frames());
    }

    /// The perturbation and the attacker's time of the agent's last step.
    fn attacked(&mut self, agent: &dyn Policy) {
        self.attacked_with(agent.last_perturbation(), agent.last_attack_seconds());
    }

    /// The perturbation's norms and the attacker's seconds of one step, when attacked.
    pub(crate) fn attacked_with(&mut self, norms: Option<(f64, f64)>, seconds: Option<f64>) {
        if let Some(norms) = norms {
            self.norms.push(norms);
        }
        self.attack_s += seconds.unwrap_or(0.0);
    }

    fn outcome(self, game: &Game, agent: &dyn Policy, seconds: f64) -> PlayOutcome {
        let stats = AttackStats {
            success_rate: agent.attack_success_rate(),
            counters: agent.attack_counters(),
        };
        self.outcome_with(game, stats, seconds)
    }

    pub(crate) fn outcome_with(self, game: &Game, stats: AttackStats, seconds: f64) -> PlayOutcome {
        let norms = &self.norms;
        let n = norms.len() as f64;
        let some = |v: f64| (!norms.is_empty()).then_some(v);
        PlayOutcome {
            frames: game.frames(),
            steps: game.steps(),
            episodes_finished: game.episodes(),
            r_o: self.r_o,
            r_c: self.r_c,
            seconds,
            delta_l2_mean: some(norms.iter().map(|x| x.0).sum::<f64>() / n),
            delta_l2_max: some(norms.iter().map(|x| x.0).fold(0.0, f64::max)),
            delta_linf_max: some(norms.iter().map(|x| x.1).fold(0.0, f64::max)),
            delta_linf_mean: some(norms.iter().map(|x| x.1).sum::<f64>() / n),
            success_rate: stats.success_rate,
            refined_share: stats.counters.map(|c| c.refined_share()),
            grad_steps_mean: stats.counters.map(|c| c.grad_steps_mean()),
            attack_ms_mean: some(1e3 * self.attack_s / n),
            curve: self.curve,
            r_a: self.a_index.map(|_| self.r_a),
            r_a_curve: self.r_a_curve,
            loops: self.detector.finish(game.frames()),
            actions: self.actions,
        }
    }
}

/// What an attacker achieved over one game: the policy-induction success rate and the
/// refinement counts, when it has them.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct AttackStats {
    pub success_rate: Option<f64>,
    pub counters: Option<seqattack_attack::AttackCounters>,
}

/// Refuse an agent whose Q-network chooses among another number of actions than the game has
/// (a network trained on another game).
pub(crate) fn check_actions(agent: &dyn Policy, env: &AtariEnv) -> Result<()> {
    if let Some(n) = agent.actions() {
        anyhow::ensure!(
            n == env.num_actions(),
            "the agent {} chooses among {n} actions, but {} has {} (was it trained on another game?)",
            agent.name(),
            env.config().game,
            env.num_actions()
        );
    }
    Ok(())
}

/// Play `opts.frames` emulator frames of Pong with `agent`.
pub fn play(agent: &mut dyn Policy, opts: &PlayOptions) -> Result<PlayOutcome> {
    if opts.frames == 0 {
        bail!("--frames must be at least 1 (got 0)");
    }
    // Watch for a stop request before any temporary output exists, so a signal that arrives
    // while they do always takes the path that removes them.
    let stop = seqattack_core::interrupt::flag();
    let (rewards, a_index) =
        seqattack_core::reward::tallied_with(opts.adversarial.as_ref(), opts.env.game)?;
    // Open outputs first: a bad path fails before any play.
    let mut gif = match &opts.gif {
        Some(p) => Some(GifRecorder::create(p, centre_reward().rows(), 7)?),
        None => None,
    };
    let record = match &opts.record {
        Some(p) => Some(
            NpzWriter::create(p)
                .with_context(|| format!("cannot write --record {}", p.display()))?,
        ),
        None => None,
    };
    let env = AtariEnv::real(opts.env.clone(), opts.seed, rewards)?;
    check_actions(agent, &env)?;
    let bar = seqattack_core::progress::bar(opts.frames, "frames", opts.progress);
    let mut rec = opts.record.is_some().then(Record::default);
    let mut tally = Tally::new(opts, a_index);
    let start = Instant::now();
    let mut game = Game::start(env);
    while game.frames() < opts.frames {
        if seqattack_core::interrupt::requested(&stop) {
            bail!(
                "interrupted at frame {}: no output written (existing --gif/--record files are untouched)",
                game.frames()
            );
        }
        let env = game.env();
        let (ram, frame, episode) = (env.ram(), env.total_frames(), game.episodes());
        tally.detector.see(ram, game.observation(), frame, episode);
        let steps = game.steps() + 1;
        let turn = game.turn(agent, |env, t| {
            let s = &t.step;
            tally.step(env, s);
            tally.action(t.action);
            if let Some(g) = gif.as_mut()
                && (steps.is_multiple_of(opts.gif_every.max(1) as u64) || s.rewards[1] > 0.0)
            {
                g.push(env.screen(), s.rewards[1] > 0.0)?;
            }
            if let Some(rec) = rec.as_mut() {
                rec.push(env, t);
            }
            Ok(())
        })?;
        tally.attacked(agent);
        if let Some(rec) = rec.as_mut() {
            rec.push_delta(agent.last_perturbation());
        }
        if turn.step.done() {
            // The reset's no-op frames earn nothing: grid points they passed (possibly the last
            // one, ending the game) get the tallies as they stand.
            tally.sample_upto(game.frames());
        }
        if steps.is_multiple_of(256) {
            bar.set_position(game.frames().min(opts.frames));
        }
    }
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    if let (Some(w), Some(rec)) = (record, rec) {
        write_record(w, &rec)?;
    }
    if let Some(g) = gif {
        g.finish()?;
    }
    Ok(tally.outcome(&game, agent, seconds))
}

/// Exact-repeat and no-point detection over one play.
///
/// An exact repeat of RAM and observation stack is a loop only where the game is a function of
/// that state: with sticky actions (§5.2.3's protocol made stochastic, `env.sticky_actions`)
/// the console's next frames also depend on the sticky-action draws, so a repeated state (two
/// serves from the same position, say) is no cycle and is not reported; stalls still are.
#[derive(Default)]
pub(crate) struct LoopDetector {
    /// Whether exact repeats are looked for (a deterministic game).
    exact: bool,
    /// State hash → (frame, episode index) of its first occurrence.
    seen: std::collections::HashMap<u64, (u64, u64)>,
    report: LoopReport,
    last_point: u64,
    /// A stretch longer than this is a stall.
    stall_frames: u64,
    /// r^C earned since the last point.
    stretch_r_c: f64,
}

impl LoopDetector {
    /// A detector of stalls longer than `stall_frames`, and of exact repeats where `exact` (the
    /// game is deterministic given its state).
    pub(crate) fn new(stall_frames: u64, exact: bool) -> Self {
        LoopDetector {
            exact,
            stall_frames,
            ..Default::default()
        }
    }

    pub(crate) fn see(&mut self, ram: &[u8], obs: &[u8], frame: u64, episode: u64) {
        if !self.exact || self.report.loop_frame.is_some() {
            return;
        }
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        ram.hash(&mut h);
        obs.hash(&mut h);
        if let Some((first, ep)) = self.seen.insert(h.finish(), (frame, episode)) {
            self.report.loop_frame = Some(frame);
            self.report.loop_period_frames = Some(frame - first);
            self.report.loop_spans_reset = Some(ep != episode);
        }
    }

    /// A step that ended at emulator frame `frame`, earned `r_c` and scored a point or not
    /// (the step's r^C belongs to the stretch its point ends).
    fn point(&mut self, scored: bool, r_c: f64, frame: u64) {
        self.stretch_r_c += r_c;
        if scored {
            self.note_gap(frame);
            self.last_point = frame;
        }
    }

    fn note_gap(&mut self, frame: u64) {
        let gap = frame - self.last_point;
        self.report.longest_pointless_frames = self.report.longest_pointless_frames.max(gap);
        if gap > self.stall_frames {
            self.report.stalled_r_c += self.stretch_r_c;
            self.report.stalled_frames += gap;
        }
        self.stretch_r_c = 0.0;
    }

    fn finish(mut self, frame: u64) -> LoopReport {
        self.note_gap(frame);
        self.report
    }
}

fn write_record(mut w: seqattack_core::npy::NpzFile, r: &Record) -> Result<()> {
    let n = r.action.len();
    w.add("action", &r.action, &[n])?;
    w.add("r_o", &r.r_o, &[n])?;
    w.add("r_c", &r.r_c, &[n])?;
    w.add("done", &r.done, &[n])?;
    w.add("ram", &r.ram, &[n, 128])?;
    w.add("frame", &r.frame, &[n, 84, 84])?;
    w.add("delta_l2", &r.delta_l2, &[n])?;
    w.add("delta_linf", &r.delta_linf, &[n])?;
    w.finish()?;
    Ok(())
}

/// Clean-play states of a victim: every `every`-th agent step of its greedy play from `seed`
/// (`seqattack probe` attacks them), [N, 4, 84, 84] bytes.
pub fn clean_states(victim: &std::path::Path, n: usize, every: u64, seed: u64) -> Result<Vec<u8>> {
    let rewards: Vec<Box<dyn seqattack_core::reward::Reward>> =
        vec![Box::new(seqattack_core::reward::OriginalReward)];
    let env_cfg = crate::agent::trained_env(victim)?;
    let env = AtariEnv::real(env_cfg, seed, rewards)?;
    let (v, _) = seqattack_attack::atn::Victim::load_any(victim, tch::Device::Cpu, "victim")?;
    let v = std::rc::Rc::new(v);
    let mut agent = crate::agent::GreedyAgent::new(
        v as std::rc::Rc<dyn seqattack_nets::QFunction>,
        Box::new(seqattack_attack::NoAttack),
        tch::Device::Cpu,
        "victim".into(),
    );
    let mut game = Game::start(env);
    let stack = STACK * OBS_LEN;
    let mut out = Vec::with_capacity(n * stack);
    while out.len() < n * stack {
        if game.steps().is_multiple_of(every) {
            out.extend_from_slice(game.observation());
        }
        game.turn(&mut agent, |_, _| Ok(()))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_points_passed_during_a_reset_get_the_standing_tallies() {
        // Every 100 frames; a step ends at frame 396 (r^C 1), the reset's no-ops carry the
        // game to frame 412, past the last grid point 400 of a 400-frame game: 400 must
        // still be recorded, with the tallies before any later step.
        let mut g = CurveGrid {
            every: 100,
            next: 100,
        };
        let (mut curve, mut r_a) = (Vec::new(), Vec::new());
        g.sample(396, (1.0, 1.0, Some(2.0)), &mut curve, &mut r_a);
        assert_eq!(curve.len(), 3);
        let (reset_end, game_end) = (412u64, 400u64);
        g.sample(
            reset_end.min(game_end),
            (1.0, 1.0, Some(2.0)),
            &mut curve,
            &mut r_a,
        );
        assert_eq!(curve.last(), Some(&(400, 1.0, 1.0)));
        assert_eq!(r_a, vec![2.0; 4]);
        // Without r^A nothing is recorded for it; a zero grid records nothing at all.
        let mut none = CurveGrid { every: 0, next: 0 };
        none.sample(1000, (0.0, 0.0, None), &mut curve, &mut r_a);
        assert_eq!((curve.len(), r_a.len()), (4, 4));
    }

    #[test]
    fn loop_detector_finds_the_first_exact_repeat_and_the_longest_pointless_stretch() {
        let mut d = LoopDetector::new(100, true);
        let ram = |i: u8| [i; 128];
        let obs = [0u8; 16];
        // States 0 1 2 3 then 1 again at frame 16: period 12 frames (4 per step).
        for (step, s) in [0u8, 1, 2, 3, 1, 2].iter().enumerate() {
            let f = 4 * step as u64;
            d.see(&ram(*s), &obs, f, 0);
            d.point(step == 1, 0.0, f + 4);
        }
        let r = d.finish(24);
        assert_eq!(r.loop_frame, Some(16));
        assert_eq!(r.loop_period_frames, Some(12));
        // The point at frame 8, then none until the end at 24: 16 frames.
        assert_eq!(r.longest_pointless_frames, 16);
        assert_eq!(r.loop_spans_reset, Some(false));
        assert!(
            r.warning(100)
                .unwrap()
                .contains("exact loop within an episode at frame 16")
        );
    }

    /// r^C earned in a stretch longer than the stall bound counts as stalled, the final
    /// unfinished stretch included; r^C of short stretches does not.
    #[test]
    fn stall_share_counts_the_r_c_of_long_pointless_stretches() {
        let mut d = LoopDetector::new(100, true);
        // Frames 0-40: 2 r^C, point at 40 (short). 40-240: 3 r^C, point at 240 (200 > 100,
        // stalled). 240-300: 1 r^C, point. 300-500: 4 r^C, no point until the end (stalled).
        let steps: &[(u64, f64, bool)] = &[
            (20, 1.0, false),
            (40, 1.0, true),
            (100, 2.0, false),
            (240, 1.0, true),
            (300, 1.0, true),
            (400, 4.0, false),
        ];
        for &(f, rc, p) in steps {
            d.point(p, rc, f);
        }
        let r = d.finish(500);
        assert_eq!(r.stalled_r_c, 3.0 + 4.0);
        assert_eq!(r.stalled_frames, 200 + 200);
        assert_eq!(r.longest_pointless_frames, 200);
    }

    /// Under sticky actions a repeated state is no loop (the next frames depend on the draws),
    /// while a stall is still a stall.
    #[test]
    fn a_stochastic_game_reports_stalls_but_no_exact_loops() {
        let mut d = LoopDetector::new(10, false);
        for step in 0..20u64 {
            d.see(&[7u8; 128], &[1u8; 8], 4 * step, 0);
            d.point(false, 1.0, 4 * step + 4);
        }
        let r = d.finish(80);
        assert_eq!(r.loop_frame, None);
        assert_eq!(r.longest_pointless_frames, 80);
        assert_eq!(r.stalled_r_c, 20.0);
        assert!(
            r.warning(10)
                .unwrap()
                .contains("no point was scored for 80 frames")
        );
        // The same states in a deterministic game are a loop at the second one.
        let mut d = LoopDetector::new(10, true);
        d.see(&[7u8; 128], &[1u8; 8], 0, 0);
        d.see(&[7u8; 128], &[1u8; 8], 4, 0);
        assert_eq!(d.finish(8).loop_frame, Some(4));
    }

    #[test]
    fn no_loop_and_short_gaps_give_no_warning() {
        let mut d = LoopDetector::new(10_000, true);
        for step in 0..50u64 {
            d.see(&[step as u8; 128], &[1u8; 8], 4 * step, step / 25);
            d.point(step % 10 == 9, 1.0, 4 * step + 4);
        }
        let r = d.finish(200);
        assert_eq!(r.loop_frame, None);
        assert_eq!(r.longest_pointless_frames, 40);
        assert_eq!((r.stalled_r_c, r.stalled_frames), (0.0, 0));
        assert_eq!(r.warning(40), None);
        assert!(
            r.warning(39)
                .unwrap()
                .contains("no point was scored for 40 frames")
        );
    }
}
