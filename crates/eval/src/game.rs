//! The game loop: the one place where an agent's steps are played (paper §5.2.3: the agent,
//! attacked or not, acts greedily on the preprocessed observation; an episode's end resets
//! the game, with the random no-ops of the DeepMind wrappers). Evaluation and `play`,
//! clean-state collection, GIF and figure frames and the environment benchmark all turn
//! through [`Game::turn`]; what they measure or draw is theirs.

use anyhow::Result;

use crate::agent::Policy;
use seqattack_core::env::{AtariEnv, OBS_LEN, STACK, Step};

/// A game being played: the environment and the observation the next step acts on.
pub struct Game {
    env: AtariEnv,
    obs: Vec<u8>,
    steps: u64,
    episodes: u64,
}

/// One agent step of a [`Game`].
pub struct Turn {
    pub action: usize,
    pub step: Step,
}

impl Game {
    /// Begin a game in `env` (reset).
    pub fn start(mut env: AtariEnv) -> Self {
        env.reset();
        Self::after_reset(env)
    }

    /// Begin a game in `env` from a given start: `noops` NoopReset frames instead of a drawn
    /// number (later resets draw as usual).
    pub fn start_with_noops(mut env: AtariEnv, noops: u32) -> Self {
        env.reset_with_noops(noops);
        Self::after_reset(env)
    }

    fn after_reset(env: AtariEnv) -> Self {
        let mut obs = vec![0u8; STACK * OBS_LEN];
        env.observation(&mut obs);
        Game {
            env,
            obs,
            steps: 0,
            episodes: 0,
        }
    }

    /// The [4, 84, 84] observation the next turn acts on, oldest frame first.
    pub fn observation(&self) -> &[u8] {
        &self.obs
    }

    pub fn env(&self) -> &AtariEnv {
        &self.env
    }

    /// Emulator frames played, the resets' no-ops included.
    pub fn frames(&self) -> u64 {
        self.env.total_frames()
    }

    /// Agent steps played.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Episodes finished.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// One agent step: `agent` acts on [`observation`](Game::observation), the emulator plays
    /// the action; `seen` is shown the environment right after the step, before an episode's
    /// end resets it (its screen, RAM and newest frame are the step's).
    pub fn turn(
        &mut self,
        agent: &mut dyn Policy,
        seen: impl FnOnce(&mut AtariEnv, &Turn) -> Result<()>,
    ) -> Result<Turn> {
        let action = agent.act(&self.obs);
        let turn = Turn {
            action,
            step: self.env.step(action),
        };
        self.steps += 1;
        seen(&mut self.env, &turn)?;
        if turn.step.done() {
            self.episodes += 1;
            self.env.reset();
        }
        self.env.observation(&mut self.obs);
        Ok(turn)
    }

    /// [`Game::turn`] with nothing to see, and the emulator frames played when this step ended
    /// its episode (counted before the reset that follows), `None` when it did not.
    pub fn turn_noting_end(&mut self, agent: &mut dyn Policy) -> Result<(Turn, Option<u64>)> {
        let mut ended_at = None;
        let turn = self.turn(agent, |env, t| {
            if t.step.done() {
                ended_at = Some(env.total_frames());
            }
            Ok(())
        })?;
        Ok((turn, ended_at))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::RandomAgent;
    use seqattack_core::env::AtariConfig;

    /// The loop counts what it played, shows `seen` the step before the reset, and acts on
    /// the observation the environment gives after it.
    #[test]
    fn a_turn_plays_one_step_and_resets_at_the_episode_end() {
        let cfg = AtariConfig {
            max_episode_frames: 400,
            ..AtariConfig::default()
        };
        let rewards = seqattack_core::reward::tallied(cfg.game);
        let mut game = Game::start(AtariEnv::real(cfg, 3, rewards).unwrap());
        let mut agent = RandomAgent::new(3, 6);
        let mut ends = 0;
        while game.episodes() < 2 {
            let before = game.frames();
            let mut frames_seen = 0;
            let t = game
                .turn(&mut agent, |env, _| {
                    frames_seen = env.total_frames();
                    Ok(())
                })
                .unwrap();
            assert!(t.action < 6);
            // Seen before any reset; the step that hits the time limit may be cut short.
            match t.step.done() {
                false => assert_eq!(frames_seen, before + 4),
                true => assert!(frames_seen > before && frames_seen <= before + 4),
            }
            ends += t.step.done() as u64;
            let mut now = vec![0u8; STACK * OBS_LEN];
            game.env().observation(&mut now);
            assert_eq!(game.observation(), &now[..]);
        }
        assert_eq!(ends, 2);
        assert!(
            game.steps() > 100,
            "two 400-frame episodes of 4-frame steps"
        );
    }
}
