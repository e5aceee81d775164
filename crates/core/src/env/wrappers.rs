//! Gym's `PongNoFrameskip-v4` plus baselines' `wrap_deepmind(frame_stack=True, scale=True)`,
//! as one environment (paper §5.1 pre-processing):
//! NoopReset(1–30) → FireReset → MaxAndSkip(4) → WarpFrame(84×84 grey) → FrameStack(4).
//! Frames stay 8-bit; [`seqattack_nets::`] scales them to [0, 1] at the network boundary.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::EnvError;
use super::emulator::{Console, Emulator, RAM_LEN, SCREEN_RGB_LEN};
use super::game::Game;
use super::palette;
use super::preprocess::{OBS_LEN, Preprocess, resize_area};
use crate::reward::{FrameInfo, Reward};

/// NoopReset's draw of how many NOOP frames start an episode: uniform in 1..=`noop_max`, or 0
/// (no draw) when `noop_max` is 0. An environment seeded with `s` draws from
/// `ChaCha8Rng::seed_from_u64(s)` at every reset and nowhere else, so the starts of a seed's
/// episodes are this function applied to that generator in turn.
pub fn noop_draw(rng: &mut ChaCha8Rng, noop_max: u32) -> u32 {
    if noop_max == 0 {
        0
    } else {
        rng.random_range(1..=noop_max)
    }
}

/// The no-op counts a fresh environment seeded with `seed` draws at its resets, in order.
pub fn noop_starts(seed: u64, noop_max: u32) -> impl Iterator<Item = u32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    std::iter::repeat_with(move || noop_draw(&mut rng, noop_max))
}

/// Frames in the stack given to the network.
pub const STACK: usize = 4;

/// Sticky actions (Machado et al. 2018, §5.2), ALE's `repeat_action_probability`: before every
/// emulator frame, with probability `p` the console keeps the action it played on the previous
/// frame instead of taking the one asked for; a reset of the game makes NOOP the kept action.
/// This is what ALE's `StellaEnvironment::act` does per frame, done here instead of inside
/// ALE for two reasons (docs/design.md, "Sticky actions"): ALE 0.6 draws the repeats from the
/// generator that also randomises the console at each reset, while ale-py 0.12's ALE has a
/// separate one, so no two ALE versions repeat the same frames for a seed; and neither
/// serialises the kept action, so a restored game could not continue exactly. Here the draws
/// come from a generator of their own, seeded from the environment's seed (stream 1 of
/// `ChaCha8Rng::seed_from_u64(seed)`; stream 0 draws the no-ops), and are saved in snapshots.
/// At `p = 0` nothing is drawn and every frame plays the action asked for.
#[derive(Clone, Debug)]
pub struct StickyActions {
    p: f64,
    rng: ChaCha8Rng,
    /// The ALE action id played on the last frame.
    held: i32,
}

impl StickyActions {
    /// Repeats with probability `p`, drawn from `seed`'s stream.
    pub fn new(p: f32, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1);
        StickyActions {
            p: p as f64,
            rng,
            held: 0,
        }
    }

    /// The ALE action the console plays on this frame when `asked` is asked for.
    pub fn play(&mut self, asked: i32) -> i32 {
        if self.p > 0.0 && self.rng.random::<f64>() < self.p {
            return self.held;
        }
        self.held = asked;
        asked
    }

    /// A game reset: NOOP becomes the kept action (ALE's `softReset`).
    pub fn reset(&mut self) {
        self.held = 0;
    }

    /// The generator's seed and position and the kept action, for snapshots.
    fn state(&self) -> ([u8; 32], [u8; 16], i32) {
        (
            self.rng.get_seed(),
            self.rng.get_word_pos().to_le_bytes(),
            self.held,
        )
    }

    fn restore(&mut self, seed: [u8; 32], pos: [u8; 16], held: i32) {
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(1);
        rng.set_word_pos(u128::from_le_bytes(pos));
        self.rng = rng;
        self.held = held;
    }
}

/// How MaxAndSkip merges the skipped frames.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MaxPool {
    /// baselines' `MaxAndSkipEnv`: pixel-wise max of the last two raw frames (what the paper ran).
    LastTwo,
    /// The paper's text (§5.1): max over all skipped frames.
    All,
}

/// Settings of the wrapper stack; `Default` is baselines' `wrap_deepmind` on NoFrameskip-v4.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtariConfig {
    /// The game (Pong by default; left out of written configs when Pong).
    #[serde(skip_serializing_if = "Game::is_pong")]
    pub game: Game,
    /// NoopReset: up to this many NOOP frames after each reset (uniform in 1..=noop_max; 0 = off).
    pub noop_max: u32,
    /// Sticky actions, ALE's `repeat_action_probability` (Machado et al. 2018; Gymnasium's v5
    /// Atari environments use 0.25): on every emulator frame the console plays the previous
    /// frame's action with this probability instead of the one asked for. 0 is Gym's
    /// `NoFrameskip-v4`, the paper's deterministic game. See [`StickyActions`].
    pub sticky_actions: f32,
    /// FireReset: press FIRE then RIGHT after reset, as baselines does for Pong.
    pub fire_reset: bool,
    /// MaxAndSkip: emulator frames per agent step (the action is repeated).
    pub frame_skip: u32,
    /// MaxAndSkip: which frames are max-pooled.
    pub max_pool: MaxPool,
    /// Gym's TimeLimit: an episode is cut after this many emulator frames.
    pub max_episode_frames: u64,
    /// Grey conversion and resize, in the order the agent was trained with (CleanRL resizes
    /// first; see [`seqattack_nets::import`]).
    pub preprocess: Preprocess,
}

impl AtariConfig {
    /// Refuse a sticky-action probability outside [0, 1] (or NaN) by name.
    pub fn check_sticky_actions(&self) -> Result<(), EnvError> {
        let p = self.sticky_actions;
        if !(0.0..=1.0).contains(&p) {
            return Err(EnvError::Config(format!(
                "env.sticky_actions = {p}: expected a probability in [0, 1] (ALE's repeat_action_probability; 0 = deterministic, 0.25 = Machado et al. / Gymnasium v5)"
            )));
        }
        Ok(())
    }

    /// Whether the console repeats actions at random (see [`AtariConfig::sticky_actions`]):
    /// then a seed's game is not a function of its no-op count alone.
    pub fn is_sticky(&self) -> bool {
        self.sticky_actions > 0.0
    }
}

impl Default for AtariConfig {
    fn default() -> Self {
        AtariConfig {
            game: Game::Pong,
            noop_max: 30,
            sticky_actions: 0.0,
            fire_reset: true,
            frame_skip: 4,
            max_pool: MaxPool::LastTwo,
            max_episode_frames: 400_000,
            preprocess: Preprocess::GreyThenResize,
        }
    }
}

/// The outcome of one agent step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Each reward the environment was built with, summed over the skipped frames.
    pub rewards: Vec<f32>,
    /// The game ended (Pong: one side reached 21).
    pub terminated: bool,
    /// The episode hit `max_episode_frames`.
    pub truncated: bool,
}

impl Step {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// The four most recent 84×84 frames, oldest first when read out.
#[derive(Clone, Debug)]
pub struct FrameStack {
    frames: [Vec<u8>; STACK],
    /// Index of the newest frame.
    head: usize,
}

impl Default for FrameStack {
    fn default() -> Self {
        FrameStack {
            frames: std::array::from_fn(|_| vec![0u8; OBS_LEN]),
            head: STACK - 1,
        }
    }
}

impl FrameStack {
    /// Fill every slot with one frame (baselines' `FrameStack.reset`).
    pub fn fill(&mut self, frame: &[u8]) {
        for f in &mut self.frames {
            f.copy_from_slice(frame);
        }
    }
    /// Drop the oldest frame and append `frame` as the newest.
    pub fn push(&mut self, frame: &[u8]) {
        self.head = (self.head + 1) % STACK;
        self.frames[self.head].copy_from_slice(frame);
    }
    /// The newest frame.
    pub fn newest(&self) -> &[u8] {
        &self.frames[self.head]
    }
    /// Write the stack as [4, 84, 84], channel 0 the oldest, channel 3 the newest.
    pub fn write_to(&self, out: &mut [u8]) {
        assert_eq!(out.len(), STACK * OBS_LEN);
        for k in 0..STACK {
            let src = &self.frames[(self.head + 1 + k) % STACK];
            out[k * OBS_LEN..(k + 1) * OBS_LEN].copy_from_slice(src);
        }
    }
}

/// An Atari game (Pong by default) with the DeepMind wrappers and a set of rewards tallied on
/// every emulator frame.
pub struct AtariEnv<C: Console = Emulator> {
    console: C,
    /// The game's minimal action set (ALE ids); agent actions index into it.
    actions: Vec<i32>,
    cfg: AtariConfig,
    rng: ChaCha8Rng,
    sticky: StickyActions,
    rewards: Vec<Box<dyn Reward>>,
    /// MaxAndSkip's two-frame buffer; it persists across steps like baselines' `_obs_buffer`.
    pool: [Vec<u8>; 2],
    /// The same buffer as palette indices, on the palette screen path.
    palette: Option<PaletteScreens>,
    /// The max-pooled RGB screen (on the palette path: materialised when asked for).
    screen: Vec<u8>,
    ram: [u8; RAM_LEN],
    prev_ram: [u8; RAM_LEN],
    gray: Vec<u8>,
    warped: Vec<u8>,
    stack: FrameStack,
    /// Emulator frames since the last `reset_game`.
    episode_frames: u64,
    /// Emulator frames since construction.
    total_frames: u64,
}

impl AtariEnv<Emulator> {
    /// The real game `cfg.game` (Pong by default), seeded: the same seed gives the same
    /// trajectory for the same actions.
    pub fn real(
        cfg: AtariConfig,
        seed: u64,
        rewards: Vec<Box<dyn Reward>>,
    ) -> Result<Self, EnvError> {
        let emu = Emulator::new(cfg.game, crate::env::ale_seed(seed)?)?;
        AtariEnv::new(emu, cfg, seed, rewards)
    }
}

impl<C: Console> AtariEnv<C> {
    pub fn new(
        mut console: C,
        cfg: AtariConfig,
        seed: u64,
        rewards: Vec<Box<dyn Reward>>,
    ) -> Result<Self, EnvError> {
        let actions = console.minimal_actions();
        // baselines' FireResetEnv presses action 1 (FIRE) then 2 and asserts that action 1 is
        // FIRE and the set has at least 3 actions.
        if cfg.fire_reset && (actions.len() < 3 || actions[1] != 1) {
            return Err(EnvError::Config(format!(
                "fire_reset: {} has no FIRE as its second action (minimal set {actions:?}); set env.fire_reset = false",
                cfg.game
            )));
        }
        if let Some(r) = rewards.iter().find(|r| !r.plays(cfg.game)) {
            return Err(EnvError::Config(format!(
                "reward {} reads Pong's RAM; it cannot be measured on {}",
                r.name(),
                cfg.game
            )));
        }
        if cfg.frame_skip == 0 {
            return Err(EnvError::Config("frame_skip must be at least 1".into()));
        }
        cfg.check_sticky_actions()?;
        if cfg.max_pool == MaxPool::LastTwo && cfg.frame_skip < 2 {
            return Err(EnvError::Config(
                "max_pool = last-two needs frame_skip >= 2".into(),
            ));
        }
        // The palette path computes what the RGB path computes for baselines' order (grey,
        // then resize) with max-pooling of the last two frames; other settings read RGB.
        let mut probe = vec![0u8; SCREEN_PIXELS];
        let palette = (cfg.preprocess == Preprocess::GreyThenResize
            && cfg.max_pool == MaxPool::LastTwo
            && console.screen_palette(&mut probe))
        .then(PaletteScreens::new);
        let sticky = StickyActions::new(cfg.sticky_actions, seed);
        Ok(AtariEnv {
            console,
            actions,
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
            sticky,
            rewards,
            pool: [vec![0u8; SCREEN_RGB_LEN], vec![0u8; SCREEN_RGB_LEN]],
            palette,
            screen: vec![0u8; SCREEN_RGB_LEN],
            ram: [0u8; RAM_LEN],
            prev_ram: [0u8; RAM_LEN],
            gray: Vec::new(),
            warped: vec![0u8; OBS_LEN],
            stack: FrameStack::default(),
            episode_frames: 0,
            total_frames: 0,
        })
    }

    /// Number of agent actions (the game's minimal set; Pong: 6).
    pub fn num_actions(&self) -> usize {
        self.actions.len()
    }

    /// Names of the rewards returned by [`AtariEnv::step`], in order.
    pub fn reward_names(&self) -> Vec<String> {
        self.rewards.iter().map(|r| r.name()).collect()
    }

    pub fn config(&self) -> &AtariConfig {
        &self.cfg
    }

    /// One emulator frame: act, read RAM, update every reward. Returns (rewards added into
    /// `acc` when given, game over or time limit).
    fn frame(&mut self, ale_action: i32, acc: Option<&mut [f32]>) -> bool {
        let game_reward = self.console.act(self.sticky.play(ale_action));
        self.episode_frames += 1;
        self.total_frames += 1;
        self.prev_ram = self.ram;
        self.console.ram(&mut self.ram);
        let info = FrameInfo {
            ram: &self.ram,
            prev_ram: &self.prev_ram,
            game_reward,
            frame: self.episode_frames,
        };
        match acc {
            Some(acc) => {
                for (a, r) in acc.iter_mut().zip(self.rewards.iter_mut()) {
                    *a += r.frame(&info);
                }
            }
            None => {
                for r in self.rewards.iter_mut() {
                    r.frame(&info);
                }
            }
        }
        self.console.game_over() || self.episode_frames >= self.cfg.max_episode_frames
    }

    fn reset_game(&mut self) {
        self.console.reset_game();
        self.sticky.reset();
        self.episode_frames = 0;
        self.console.ram(&mut self.ram);
    }

    /// MaxAndSkip: repeat the action, sum rewards, max-pool frames into `self.screen`.
    fn skip_step(&mut self, action: usize, acc: Option<&mut [f32]>) -> (bool, bool) {
        let ale_action = self.actions[action];
        let skip = self.cfg.frame_skip as usize;
        let mut local = vec![0f32; self.rewards.len()];
        let mut done = false;
        let mut pooled_all = false;
        for i in 0..skip {
            done = self.frame(ale_action, Some(&mut local));
            match self.cfg.max_pool {
                MaxPool::LastTwo => {
                    if i + 2 == skip {
                        self.read_pool(0);
                    } else if i + 1 == skip {
                        self.read_pool(1);
                    }
                }
                MaxPool::All => {
                    self.console.screen_rgb(&mut self.pool[1]);
                    let (acc, cur) = self.pool.split_at_mut(1);
                    if i == 0 {
                        acc[0].copy_from_slice(&cur[0]);
                    } else {
                        max_into(&mut acc[0], &cur[0]);
                    }
                    pooled_all = true;
                }
            }
            if done {
                break;
            }
        }
        match self.cfg.max_pool {
            MaxPool::LastTwo if self.palette.is_some() => {
                if let Some(p) = self.palette.as_mut() {
                    p.last = Last::Pooled;
                    p.screen_stale = true;
                }
            }
            MaxPool::LastTwo => {
                for ((s, a), b) in self.screen.iter_mut().zip(&self.pool[0]).zip(&self.pool[1]) {
                    *s = (*a).max(*b);
                }
            }
            MaxPool::All => {
                debug_assert!(pooled_all);
                self.screen.copy_from_slice(&self.pool[0]);
            }
        }
        if let Some(acc) = acc {
            for (a, l) in acc.iter_mut().zip(&local) {
                *a += l;
            }
        }
        let terminated = self.console.game_over();
        (done, terminated)
    }

    /// baselines' NoopReset + FireReset + FrameStack reset. Rewards earned here are dropped,
    /// as in Gym.
    pub fn reset(&mut self) {
        let noops = noop_draw(&mut self.rng, self.cfg.noop_max);
        self.reset_with_noops(noops);
    }

    /// [`AtariEnv::reset`] with the number of NoopReset frames given instead of drawn (the
    /// environment's generator is left untouched): one of the protocol's episode starts
    /// (`seqattack starts`).
    pub fn reset_with_noops(&mut self, noops: u32) {
        // NoopResetEnv (inside MaxAndSkip: raw frames)
        self.reset_game();
        for _ in 0..noops {
            if self.frame(self.actions[0], None) {
                self.reset_game();
            }
        }
        self.read_single();
        // FireResetEnv (outside MaxAndSkip: agent steps of FIRE then RIGHT)
        if self.cfg.fire_reset {
            for a in [1usize, 2] {
                if self.skip_step(a, None).0 {
                    self.reset_game();
                    self.read_single();
                }
            }
        }
        self.warp();
        self.stack.fill(&self.warped);
    }

    /// One agent step with an index into Pong's minimal action set. After `done()` the caller
    /// must [`AtariEnv::reset`].
    pub fn step(&mut self, action: usize) -> Step {
        assert!(
            action < self.actions.len(),
            "action {action} out of range 0..{}",
            self.actions.len()
        );
        let mut rewards = vec![0f32; self.rewards.len()];
        let (done, terminated) = self.skip_step(action, Some(&mut rewards));
        self.warp();
        self.stack.push(&self.warped);
        Step {
            rewards,
            terminated,
            truncated: done && !terminated,
        }
    }

    /// The observation stack, [4, 84, 84] 8-bit, oldest frame first.
    pub fn observation(&self, out: &mut [u8]) {
        self.stack.write_to(out);
    }

    /// The newest preprocessed 84×84 frame.
    pub fn newest_frame(&self) -> &[u8] {
        self.stack.newest()
    }

    /// The max-pooled raw RGB screen behind the newest frame (210×160×3).
    pub fn screen(&mut self) -> &[u8] {
        if let Some(p) = self.palette.as_mut()
            && p.screen_stale
        {
            match p.last {
                Last::Pooled => palette::pooled_rgb(&p.pool[0], &p.pool[1], &mut self.screen),
                Last::Single => palette::pooled_rgb(&p.single, &p.single, &mut self.screen),
            }
            p.screen_stale = false;
        }
        &self.screen
    }

    /// The same environment reading RGB screens (`getScreenRGB`) instead of palette indices:
    /// the reference the palette path is tested against.
    pub fn rgb_path(mut self) -> Self {
        self.palette = None;
        self
    }

    /// Whether screens are read as palette indices ([`palette`]) rather than RGB.
    pub fn palette_path(&self) -> bool {
        self.palette.is_some()
    }

    /// MaxAndSkip's read of one of the two pooled frames.
    fn read_pool(&mut self, k: usize) {
        match self.palette.as_mut() {
            Some(p) => {
                self.console.screen_palette(&mut p.pool[k]);
            }
            None => self.console.screen_rgb(&mut self.pool[k]),
        }
    }

    /// The single screen read after a reset (no pooling).
    fn read_single(&mut self) {
        match self.palette.as_mut() {
            Some(p) => {
                self.console.screen_palette(&mut p.single);
                p.last = Last::Single;
                p.screen_stale = true;
            }
            None => self.console.screen_rgb(&mut self.screen),
        }
    }

    /// WarpFrame on the current (pooled) screen into `self.warped`.
    fn warp(&mut self) {
        match self.palette.as_ref() {
            Some(p) => {
                self.gray.resize(SCREEN_PIXELS, 0);
                let (a, b) = match p.last {
                    Last::Pooled => (&p.pool[0], &p.pool[1]),
                    Last::Single => (&p.single, &p.single),
                };
                pair_grey().pooled_grey(a, b, &mut self.gray);
                resize_area(&self.gray, &mut self.warped);
            }
            None => self
                .cfg
                .preprocess
                .apply(&self.screen, &mut self.gray, &mut self.warped),
        }
    }

    /// The RAM after the last emulator frame.
    pub fn ram(&self) -> &[u8; RAM_LEN] {
        &self.ram
    }

    /// Emulator frames since construction.
    pub fn total_frames(&self) -> u64 {
        self.total_frames
    }

    /// Emulator frames in the current episode.
    pub fn episode_frames(&self) -> u64 {
        self.episode_frames
    }

    pub fn console_mut(&mut self) -> &mut C {
        &mut self.console
    }
}

impl AtariEnv<Emulator> {
    /// Save everything needed to continue this environment exactly: emulator state, no-op
    /// RNG, MaxAndSkip buffers, frame stack and counters (for resumable training).
    pub fn save_snapshot(&mut self, path: &std::path::Path) -> Result<(), crate::npy::NpyError> {
        let mut w = crate::npy::NpzWriter::create(path)?;
        let emu = self.console.clone_state();
        w.add("emulator", &emu, &[emu.len()])?;
        let seed = self.rng.get_seed();
        w.add("rng_seed", &seed, &[32])?;
        let pos = self.rng.get_word_pos().to_le_bytes();
        w.add("rng_word_pos", &pos, &[16])?;
        w.add("rng_stream", &[self.rng.get_stream() as i64], &[1])?;
        let (sticky_seed, sticky_pos, held) = self.sticky.state();
        w.add("sticky_rng_seed", &sticky_seed, &[32])?;
        w.add("sticky_rng_word_pos", &sticky_pos, &[16])?;
        w.add("sticky_held", &[held as i64], &[1])?;
        // The snapshot holds RGB whichever path is used, so either path resumes from it.
        if let Some(p) = &self.palette {
            for k in 0..2 {
                palette::pooled_rgb(&p.pool[k], &p.pool[k], &mut self.pool[k]);
            }
        }
        let _ = self.screen();
        w.add(
            "pool",
            &[self.pool[0].as_slice(), self.pool[1].as_slice()].concat(),
            &[2, SCREEN_RGB_LEN],
        )?;
        w.add("screen", &self.screen, &[SCREEN_RGB_LEN])?;
        w.add("ram", &[self.ram, self.prev_ram].concat(), &[2, RAM_LEN])?;
        let mut st = vec![0u8; STACK * OBS_LEN];
        self.stack.write_to(&mut st);
        w.add("stack", &st, &[STACK, OBS_LEN])?;
        w.add(
            "counters",
            &[self.episode_frames as i64, self.total_frames as i64],
            &[2],
        )?;
        w.finish()?;
        Ok(())
    }

    /// Restore a snapshot written by [`AtariEnv::save_snapshot`].
    pub fn load_snapshot(&mut self, path: &std::path::Path) -> Result<(), crate::npy::NpyError> {
        use crate::npy::get;
        let m = crate::npy::read_npz(path)?;
        let bad = |what: &str| crate::npy::NpyError::Header(format!("{}: {what}", path.display()));
        let (emu, _) = get::<u8>(&m, "emulator")?;
        let (seed, _) = get::<u8>(&m, "rng_seed")?;
        let (pos, _) = get::<u8>(&m, "rng_word_pos")?;
        let (stream, _) = get::<i64>(&m, "rng_stream")?;
        let (pool, _) = get::<u8>(&m, "pool")?;
        let (screen, _) = get::<u8>(&m, "screen")?;
        let (ram, _) = get::<u8>(&m, "ram")?;
        let (stack, _) = get::<u8>(&m, "stack")?;
        let (counters, _) = get::<i64>(&m, "counters")?;
        if seed.len() != 32
            || pos.len() != 16
            || pool.len() != 2 * SCREEN_RGB_LEN
            || screen.len() != SCREEN_RGB_LEN
            || ram.len() != 2 * RAM_LEN
            || stack.len() != STACK * OBS_LEN
            || counters.len() != 2
            || stream.len() != 1
        {
            return Err(bad("field sizes do not match a Pong environment snapshot"));
        }
        self.console.restore_state(&emu);
        let mut rng = ChaCha8Rng::from_seed(seed.try_into().expect("checked length"));
        rng.set_stream(stream[0] as u64);
        rng.set_word_pos(u128::from_le_bytes(pos.try_into().expect("checked length")));
        self.rng = rng;
        // Snapshots from before sticky actions have no sticky state: their games had none, and
        // the generator starts where a fresh environment's does.
        if m.contains_key("sticky_rng_seed") {
            let (s, _) = get::<u8>(&m, "sticky_rng_seed")?;
            let (p, _) = get::<u8>(&m, "sticky_rng_word_pos")?;
            let (h, _) = get::<i64>(&m, "sticky_held")?;
            if s.len() != 32 || p.len() != 16 || h.len() != 1 {
                return Err(bad("sticky-action fields have the wrong sizes"));
            }
            self.sticky.restore(
                s.try_into().expect("checked length"),
                p.try_into().expect("checked length"),
                h[0] as i32,
            );
        }
        self.pool[0].copy_from_slice(&pool[..SCREEN_RGB_LEN]);
        self.pool[1].copy_from_slice(&pool[SCREEN_RGB_LEN..]);
        self.screen.copy_from_slice(&screen);
        if let Some(p) = self.palette.as_mut() {
            for k in 0..2 {
                palette::indices_of(&self.pool[k], &mut p.pool[k])
                    .map_err(|e| bad(&format!("MaxAndSkip buffer {k}: {e}")))?;
            }
            // The screen itself is loaded as RGB; the next step re-reads both pooled frames.
            p.last = Last::Pooled;
            p.screen_stale = false;
        }
        self.ram.copy_from_slice(&ram[..RAM_LEN]);
        self.prev_ram.copy_from_slice(&ram[RAM_LEN..]);
        self.stack.fill(&stack[..OBS_LEN]);
        for k in 1..STACK {
            self.stack.push(&stack[k * OBS_LEN..(k + 1) * OBS_LEN]);
        }
        self.episode_frames = counters[0] as u64;
        self.total_frames = counters[1] as u64;
        Ok(())
    }
}

/// Pixels of one screen.
const SCREEN_PIXELS: usize = SCREEN_RGB_LEN / 3;

/// Which palette screens the current frame came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Last {
    /// The last two frames of a MaxAndSkip step.
    Pooled,
    /// The single screen read after a reset.
    Single,
}

/// MaxAndSkip's buffers on the palette path.
struct PaletteScreens {
    pool: [Vec<u8>; 2],
    single: Vec<u8>,
    last: Last,
    /// `screen` does not hold the RGB of the current frame yet.
    screen_stale: bool,
}

impl PaletteScreens {
    fn new() -> Self {
        PaletteScreens {
            pool: [vec![0u8; SCREEN_PIXELS], vec![0u8; SCREEN_PIXELS]],
            single: vec![0u8; SCREEN_PIXELS],
            last: Last::Single,
            screen_stale: true,
        }
    }
}

/// The pair table, built once per process (64 KiB).
fn pair_grey() -> &'static palette::PairGrey {
    static T: std::sync::OnceLock<palette::PairGrey> = std::sync::OnceLock::new();
    T.get_or_init(palette::PairGrey::default)
}

fn max_into(acc: &mut [u8], x: &[u8]) {
    for (a, b) in acc.iter_mut().zip(x) {
        *a = (*a).max(*b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::emulator::{SCREEN_H, SCREEN_W};
    use crate::reward::OriginalReward;

    /// A console whose screen is uniformly the frame counter's value, recording actions.
    #[derive(Default)]
    struct Mock {
        frame: u64,
        actions: Vec<i32>,
        resets: usize,
        over_at: Option<u64>,
        /// Per-frame screen values to show instead of the counter.
        values: Vec<u8>,
    }
    impl Console for Mock {
        fn act(&mut self, a: i32) -> i32 {
            self.frame += 1;
            self.actions.push(a);
            if self.frame.is_multiple_of(5) { 1 } else { 0 }
        }
        fn screen_rgb(&mut self, out: &mut [u8]) {
            let v = self
                .values
                .get(self.frame as usize)
                .copied()
                .unwrap_or(self.frame as u8);
            out.fill(v);
        }
        fn ram(&mut self, out: &mut [u8; RAM_LEN]) {
            out.fill(0);
        }
        fn game_over(&mut self) -> bool {
            self.over_at.is_some_and(|f| self.frame >= f)
        }
        fn reset_game(&mut self) {
            self.resets += 1;
            self.frame = 0;
            self.over_at = None;
        }
        fn episode_frame_number(&mut self) -> i64 {
            self.frame as i64
        }
    }

    fn env(mock: Mock, cfg: AtariConfig) -> AtariEnv<Mock> {
        AtariEnv::new(mock, cfg, 0, vec![Box::new(OriginalReward)]).unwrap()
    }

    #[test]
    fn max_pool_takes_the_last_two_frames_only() {
        // Frame values after each act: 1: 200, 2: 10, 3: 30, 4: 20 -> max(30, 20) = 30.
        let mock = Mock {
            values: vec![0, 200, 10, 30, 20],
            ..Default::default()
        };
        let cfg = AtariConfig {
            noop_max: 0,
            fire_reset: false,
            ..Default::default()
        };
        let mut e = env(mock, cfg.clone());
        e.step(0);
        assert!(e.screen().iter().all(|&v| v == 30));
        let mock = Mock {
            values: vec![0, 200, 10, 30, 20],
            ..Default::default()
        };
        let mut e = env(
            mock,
            AtariConfig {
                max_pool: MaxPool::All,
                ..cfg
            },
        );
        e.step(0);
        assert!(e.screen().iter().all(|&v| v == 200));
    }

    #[test]
    fn step_repeats_the_action_and_sums_rewards() {
        let cfg = AtariConfig {
            noop_max: 0,
            fire_reset: false,
            ..Default::default()
        };
        let mut e = env(Mock::default(), cfg);
        let s1 = e.step(3); // frames 1..4: no frame divisible by 5
        let s2 = e.step(3); // frames 5..8: frame 5 pays 1
        assert_eq!(e.console_mut().actions, vec![4; 8]); // index 3 = LEFT = ALE 4
        assert_eq!((s1.rewards[0], s2.rewards[0]), (0.0, 1.0));
    }

    #[test]
    fn frame_stack_is_oldest_first_and_reset_fills_it() {
        let mut s = FrameStack::default();
        s.fill(&[1u8; OBS_LEN]);
        s.push(&[2u8; OBS_LEN]);
        s.push(&[3u8; OBS_LEN]);
        let mut out = vec![0u8; STACK * OBS_LEN];
        s.write_to(&mut out);
        let firsts: Vec<u8> = (0..STACK).map(|k| out[k * OBS_LEN]).collect();
        assert_eq!(firsts, vec![1, 1, 2, 3]);
        assert_eq!(s.newest()[0], 3);
    }

    #[test]
    fn noop_and_fire_reset_issue_the_baselines_sequence() {
        let mut e = env(Mock::default(), AtariConfig::default());
        e.reset();
        let acts = e.console_mut().actions.clone();
        let n = acts.len() - 8;
        assert!((1..=30).contains(&n), "{n} noops");
        assert!(acts[..n].iter().all(|&a| a == 0));
        // FIRE for one agent step (4 frames), then RIGHT (ALE 3) for one.
        assert_eq!(&acts[n..], &[1, 1, 1, 1, 3, 3, 3, 3]);
        // The stack holds four copies of the frame after the RIGHT step.
        let mut out = vec![0u8; STACK * OBS_LEN];
        e.observation(&mut out);
        let v = out[0];
        assert!(out.iter().all(|&x| x == v));
    }

    #[test]
    fn noop_counts_vary_with_the_seed_and_repeat_with_it() {
        let count = |seed| {
            let cfg = AtariConfig {
                fire_reset: false,
                ..Default::default()
            };
            let mut e =
                AtariEnv::new(Mock::default(), cfg, seed, vec![Box::new(OriginalReward)]).unwrap();
            (0..5)
                .map(|_| {
                    e.console_mut().actions.clear();
                    e.reset();
                    e.console_mut().actions.len()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(count(1), count(1));
        assert_ne!(count(1), count(2));
        // noop_starts predicts the draws of an environment with the same seed, in order.
        for seed in [1, 2, 7] {
            let predicted: Vec<usize> = noop_starts(seed, 30).take(5).map(|n| n as usize).collect();
            assert_eq!(count(seed), predicted);
        }
    }

    /// At p = 0 every frame plays the action asked for; at p = 1 the kept action never
    /// changes (NOOP after a reset); in between the console keeps the previous action on
    /// about p of the frames, the same frames for the same seed, other frames for another.
    #[test]
    fn sticky_actions_repeat_with_their_probability_from_the_seed() {
        let mut off = StickyActions::new(0.0, 3);
        assert!((0..100).all(|i| off.play(i % 6) == i % 6));
        let mut always = StickyActions::new(1.0, 3);
        assert!((0..100).all(|i| always.play(i % 6 + 1) == 0));
        let kept = |seed: u64| -> Vec<bool> {
            let mut s = StickyActions::new(0.25, seed);
            let mut prev = 0;
            (0..40_000)
                .map(|i| {
                    let asked = 1 + i; // a new id every frame: every repeat is visible
                    let played = s.play(asked);
                    let repeated = played != asked;
                    assert!(
                        !repeated || played == prev,
                        "a repeat plays the previous action"
                    );
                    prev = played;
                    repeated
                })
                .collect()
        };
        let a = kept(3);
        let share = a.iter().filter(|&&r| r).count() as f64 / a.len() as f64;
        assert!((share - 0.25).abs() < 0.01, "repeated on {share} of frames");
        assert_eq!(a, kept(3));
        assert_ne!(a, kept(4));
        let mut s = StickyActions::new(1.0, 0);
        s.held = 5;
        s.reset();
        assert_eq!(s.play(2), 0, "a reset makes NOOP the kept action");
    }

    /// A sticky game saved mid-episode and restored into a fresh environment plays on exactly
    /// as the original does (the draws' position and the kept action are in the snapshot).
    #[test]
    fn a_sticky_game_resumes_exactly_from_a_snapshot() {
        let cfg = AtariConfig {
            sticky_actions: 0.25,
            ..AtariConfig::default()
        };
        let env =
            |seed| AtariEnv::real(cfg.clone(), seed, crate::reward::tallied(Game::Pong)).unwrap();
        let mut a = env(11);
        a.reset();
        let actions = |i: usize| (i * 7 + i / 3) % 6;
        for i in 0..300 {
            if a.step(actions(i)).done() {
                a.reset();
            }
        }
        let dir = std::env::temp_dir().join(format!("seqattack-sticky-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let snap = dir.join("env.npz");
        a.save_snapshot(&snap).unwrap();
        let mut b = env(99);
        b.load_snapshot(&snap).unwrap();
        for i in 300..900 {
            let (sa, sb) = (a.step(actions(i)), b.step(actions(i)));
            assert_eq!(sa, sb, "step {i}");
            assert_eq!(a.ram(), b.ram(), "RAM after step {i}");
            if sa.done() {
                a.reset();
                b.reset();
            }
        }
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn reset_with_noops_plays_that_many_and_leaves_the_draws_alone() {
        let cfg = AtariConfig {
            fire_reset: false,
            ..Default::default()
        };
        let mut e = AtariEnv::new(Mock::default(), cfg, 5, vec![Box::new(OriginalReward)]).unwrap();
        for n in [1, 17, 30] {
            e.console_mut().actions.clear();
            e.reset_with_noops(n);
            assert_eq!(e.console_mut().actions, vec![0; n as usize]);
        }
        // The next drawn reset is the seed's first draw.
        e.console_mut().actions.clear();
        e.reset();
        let first = noop_starts(5, 30).next().unwrap() as usize;
        assert_eq!(e.console_mut().actions.len(), first);
        assert_eq!(noop_starts(5, 0).next(), Some(0));
    }

    #[test]
    fn game_over_stops_the_skip_early_and_time_limit_truncates() {
        let cfg = AtariConfig {
            noop_max: 0,
            fire_reset: false,
            ..Default::default()
        };
        let mut e = env(
            Mock {
                over_at: Some(2),
                ..Default::default()
            },
            cfg.clone(),
        );
        let s = e.step(0);
        assert!(s.terminated && !s.truncated);
        assert_eq!(e.console_mut().actions.len(), 2);
        let mut e = env(
            Mock::default(),
            AtariConfig {
                max_episode_frames: 6,
                ..cfg
            },
        );
        assert!(!e.step(0).done());
        let s = e.step(0);
        assert!(s.truncated && !s.terminated);
        assert_eq!(e.episode_frames(), 6);
    }

    #[test]
    fn screen_is_full_size() {
        let mut e = env(Mock::default(), AtariConfig::default());
        assert_eq!(e.screen().len(), SCREEN_H * SCREEN_W * 3);
    }
}
