//! The Arcade Learning Environment (ALE 0.6.0 via `ale-sys`) with the settings of Gym's
//! `PongNoFrameskip-v4`: no sticky actions (`repeat_action_probability = 0`), frameskip 1,
//! the minimal action set. `ale::Ale` cannot set floats before the ROM loads, so this module
//! talks to `ale_sys` directly (docs/design.md, "The emulator").

use std::ffi::CString;
use std::path::PathBuf;

use ale_sys::ALEInterface;

use super::EnvError;
use super::game::Game;

/// Screen height of the NTSC Atari frame.
pub const SCREEN_H: usize = 210;
/// Screen width of the NTSC Atari frame.
pub const SCREEN_W: usize = 160;
/// Bytes of one RGB screen.
pub const SCREEN_RGB_LEN: usize = SCREEN_H * SCREEN_W * 3;
/// Bytes of Atari 2600 RAM.
pub use crate::game::RAM_LEN;
/// Pong's minimal action set, as ALE action ids: NOOP, FIRE, RIGHT, LEFT, RIGHTFIRE, LEFTFIRE.
pub const PONG_ACTIONS: [i32; 6] = [0, 1, 3, 4, 11, 12];
/// The number of Pong's actions: the output width of every Pong Q-network and the one-hot
/// planes of a target-conditioned ATN.
pub const PONG_NUM_ACTIONS: i64 = PONG_ACTIONS.len() as i64;
/// Human-readable names of [`PONG_ACTIONS`].
pub const PONG_ACTION_NAMES: [&str; 6] = ["NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE"];

/// What the wrappers need from an Atari console; implemented by [`Emulator`] and by mocks in
/// the wrapper tests.
pub trait Console {
    /// Advance one emulator frame with an ALE action id; returns the game's reward.
    fn act(&mut self, action: i32) -> i32;
    /// The current screen as 210×160×3 RGB bytes.
    fn screen_rgb(&mut self, out: &mut [u8]);
    /// The current screen as 210×160 indices into ALE's NTSC palette
    /// ([`super::palette::NTSC_PALETTE`]), when the console has them: returns false (and
    /// writes nothing) otherwise, and the wrappers then use [`Console::screen_rgb`].
    fn screen_palette(&mut self, out: &mut [u8]) -> bool {
        let _ = out;
        false
    }
    /// The 128 bytes of RAM.
    fn ram(&mut self, out: &mut [u8; RAM_LEN]);
    fn game_over(&mut self) -> bool;
    fn reset_game(&mut self);
    /// Frames since the last reset.
    fn episode_frame_number(&mut self) -> i64;
    /// The game's minimal action set, as ALE action ids (mocks play Pong's).
    fn minimal_actions(&mut self) -> Vec<i32> {
        PONG_ACTIONS.to_vec()
    }
}

/// One ALE instance running a ROM shipped by the `ale` crate (Pong: md5
/// 60e0ea3cbe0913d39803477945e9e5ec, the one ale-py 0.12.1 ships).
pub struct Emulator {
    ptr: *mut ALEInterface,
    actions: Vec<i32>,
}

// The ALE instance is owned exclusively; moving it to another thread is safe.
unsafe impl Send for Emulator {}

/// The ALE `random_seed` for emulator seed `seed`. ALE reads 0 as "seed from the clock"
/// (`OSystem::resetRNGSeed`), and its RNG sets the RIOT timer at every reset, which some games
/// read (Boxing plays differently from run to run under seed 0). Seed 0 is therefore given
/// `i32::MAX`, which [`crate::env::ale_seed`] never hands out; every other seed is itself.
pub fn ale_random_seed(seed: i32) -> i32 {
    if seed == 0 { i32::MAX } else { seed }
}

impl Emulator {
    /// Start ALE with Gym NoFrameskip-v4 settings and load Pong.
    pub fn pong(seed: i32) -> Result<Self, EnvError> {
        Emulator::new(Game::Pong, seed)
    }

    /// Start ALE with Gym NoFrameskip-v4 settings (no sticky actions) and load `game`.
    pub fn new(game: Game, seed: i32) -> Result<Self, EnvError> {
        unsafe { ale_sys::setLoggerMode(2) }; // Error only: silences the md5 warning
        let ptr = unsafe { ale_sys::ALE_new() };
        if ptr.is_null() {
            return Err(EnvError::Emulator("ALE_new returned null".into()));
        }
        let mut emu = Emulator {
            ptr,
            actions: vec![],
        };
        emu.set_int("random_seed", ale_random_seed(seed));
        emu.set_float("repeat_action_probability", 0.0);
        let path = rom_path(game)?;
        let c = CString::new(path.to_string_lossy().as_bytes()).map_err(|_| {
            EnvError::Emulator(format!("ROM path {} has a NUL byte", path.display()))
        })?;
        unsafe { ale_sys::loadROM(emu.ptr, c.as_ptr()) };
        let mut acts = [0i32; 18];
        let n = unsafe { ale_sys::getMinimalActionSize(emu.ptr) } as usize;
        if n == 0 || n > acts.len() {
            return Err(EnvError::Emulator(format!(
                "{game}: ALE reports {n} minimal actions (did the ROM load?)"
            )));
        }
        unsafe { ale_sys::getMinimalActionSet(emu.ptr, acts.as_mut_ptr()) };
        emu.actions = acts[..n].to_vec();
        if game == Game::Pong && emu.actions != PONG_ACTIONS {
            return Err(EnvError::Emulator(format!(
                "unexpected minimal action set for Pong {:?}, expected {PONG_ACTIONS:?}",
                emu.actions
            )));
        }
        Ok(emu)
    }

    /// The size of the game's minimal action set.
    pub fn action_count(&mut self) -> usize {
        self.actions.len()
    }

    /// The `random_seed` ALE was given (see [`ale_random_seed`]).
    pub fn random_seed(&self) -> i32 {
        let k = CString::new("random_seed").expect("static key");
        unsafe { ale_sys::getInt(self.ptr, k.as_ptr()) }
    }

    fn set_int(&self, key: &str, v: i32) {
        let k = CString::new(key).expect("static key");
        unsafe { ale_sys::setInt(self.ptr, k.as_ptr(), v) }
    }

    fn set_float(&self, key: &str, v: f32) {
        let k = CString::new(key).expect("static key");
        unsafe { ale_sys::setFloat(self.ptr, k.as_ptr(), v) }
    }

    /// Snapshot of the full emulator state (for rendering side-by-side rollouts).
    pub fn clone_state(&mut self) -> Vec<u8> {
        unsafe {
            let st = ale_sys::cloneSystemState(self.ptr);
            let len = ale_sys::encodeStateLen(st) as usize;
            let mut buf = vec![0u8; len];
            ale_sys::encodeState(st, buf.as_mut_ptr() as *mut _, len as i32);
            ale_sys::deleteState(st);
            buf
        }
    }

    /// Restore a snapshot from [`Emulator::clone_state`].
    pub fn restore_state(&mut self, buf: &[u8]) {
        unsafe {
            let st = ale_sys::decodeState(buf.as_ptr() as *const _, buf.len() as i32);
            ale_sys::restoreSystemState(self.ptr, st);
            ale_sys::deleteState(st);
        }
    }
}

impl Console for Emulator {
    fn act(&mut self, action: i32) -> i32 {
        unsafe { ale_sys::act(self.ptr, action) }
    }
    fn screen_rgb(&mut self, out: &mut [u8]) {
        assert_eq!(out.len(), SCREEN_RGB_LEN);
        unsafe { ale_sys::getScreenRGB(self.ptr, out.as_mut_ptr()) }
    }
    fn screen_palette(&mut self, out: &mut [u8]) -> bool {
        assert_eq!(out.len(), SCREEN_H * SCREEN_W);
        unsafe { ale_sys::getScreen(self.ptr, out.as_mut_ptr()) }
        true
    }
    fn ram(&mut self, out: &mut [u8; RAM_LEN]) {
        unsafe { ale_sys::getRAM(self.ptr, out.as_mut_ptr()) }
    }
    fn game_over(&mut self) -> bool {
        unsafe { ale_sys::game_over(self.ptr) }
    }
    fn reset_game(&mut self) {
        unsafe { ale_sys::reset_game(self.ptr) }
    }
    fn episode_frame_number(&mut self) -> i64 {
        unsafe { ale_sys::getEpisodeFrameNumber(self.ptr) as i64 }
    }
    fn minimal_actions(&mut self) -> Vec<i32> {
        self.actions.clone()
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        unsafe { ale_sys::ALE_del(self.ptr) }
    }
}

/// ALE loads ROMs from files: each bundled ROM is written once into a directory of the temp
/// dir named by its checksum, shared by every process (written atomically, so concurrent
/// processes never see half a ROM, and nothing is left behind per process).
fn rom_path(game: Game) -> Result<PathBuf, EnvError> {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static PATHS: OnceLock<Mutex<HashMap<Game, Result<PathBuf, String>>>> = OnceLock::new();
    let mut paths = PATHS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    paths
        .entry(game)
        .or_insert_with(|| {
            let rom = game.rom();
            let data = rom.data();
            let dir =
                std::env::temp_dir().join(format!("seqattack-rom-{:08x}", crc32fast::hash(data)));
            std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            let p = dir.join(rom.filename());
            if std::fs::read(&p).ok().as_deref() != Some(data) {
                crate::output::write(&p, data).map_err(|e| format!("{}: {e}", p.display()))?;
            }
            Ok(p)
        })
        .clone()
        .map_err(EnvError::Emulator)
}
