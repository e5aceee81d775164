//! Agents and the game loop: what plays (a DQN, an imported agent, a random player, each
//! with or without an attacker), `play` (one game, GIFs, recordings, clean-state
//! collection) and the paper's evaluation protocol (greedy, seeds × 40 000 frames).

pub mod agent;
pub mod eval;
pub mod game;
pub mod lockstep;
pub mod play;
pub mod select;
pub mod starts;
