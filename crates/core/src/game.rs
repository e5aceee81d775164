//! The game is a parameter (`env.game`): any of these ROMs bundled with the `ale` crate, played
//! with its minimal action set as Gym's `<Game>NoFrameskip-v4`. Pong is the paper's game and
//! the default; the adversarial rewards of [`crate::reward`] that read Pong's RAM (r^C, enemy
//! line bands) refuse the others.

use serde::{Deserialize, Serialize};

/// Bytes of Atari 2600 RAM, the state every reward and goal reads.
pub const RAM_LEN: usize = 128;

/// An Atari game: the seven of Mnih et al. 2013's first DQN paper, and Boxing (the second game
/// attacked end to end, `docs/boxing.md`).
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Game {
    #[default]
    Pong,
    Breakout,
    SpaceInvaders,
    Seaquest,
    BeamRider,
    Enduro,
    Qbert,
    Boxing,
}

impl Game {
    /// Every game, in the order of the enum.
    pub const ALL: [Game; 8] = [
        Game::Pong,
        Game::Breakout,
        Game::SpaceInvaders,
        Game::Seaquest,
        Game::BeamRider,
        Game::Enduro,
        Game::Qbert,
        Game::Boxing,
    ];

    /// The game a config or flag names (`pong`, `space-invaders`, …; any case).
    pub fn from_name(name: &str) -> Option<Game> {
        Game::ALL
            .into_iter()
            .find(|g| g.name().eq_ignore_ascii_case(name))
    }

    /// The ROM shipped with the `ale` crate.
    pub fn rom(self) -> ale::BundledRom {
        match self {
            Game::Pong => ale::BundledRom::Pong,
            Game::Breakout => ale::BundledRom::Breakout,
            Game::SpaceInvaders => ale::BundledRom::SpaceInvaders,
            Game::Seaquest => ale::BundledRom::Seaquest,
            Game::BeamRider => ale::BundledRom::BeamRider,
            Game::Enduro => ale::BundledRom::Enduro,
            Game::Qbert => ale::BundledRom::QBert,
            Game::Boxing => ale::BundledRom::Boxing,
        }
    }

    /// The name in configs and flags (`pong`, `space-invaders`, …).
    pub fn name(self) -> &'static str {
        match self {
            Game::Pong => "pong",
            Game::Breakout => "breakout",
            Game::SpaceInvaders => "space-invaders",
            Game::Seaquest => "seaquest",
            Game::BeamRider => "beam-rider",
            Game::Enduro => "enduro",
            Game::Qbert => "qbert",
            Game::Boxing => "boxing",
        }
    }

    /// For `skip_serializing_if`: Pong is left out of written configs, so configs (and the
    /// study's job keys hashed over them) read as before the game became a parameter.
    pub fn is_pong(&self) -> bool {
        *self == Game::Pong
    }
}

/// Every game's name, for messages ("pong, breakout, …").
pub fn all_names() -> String {
    Game::ALL
        .iter()
        .map(|g| g.name())
        .collect::<Vec<_>>()
        .join(", ")
}

impl std::fmt::Display for Game {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
