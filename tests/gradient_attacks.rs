//! PGD and the verified attack on the shipped models, in real Pong: both stay inside their
//! ball (L2 and L∞), the verified attack never does worse than what it verifies, and where it
//! makes the victim follow its director on every step the attacked victim replays the
//! director's own game frame for frame. Bad combinations of flags are refused by name.

mod common;
use common::py as common_py;

use seqattack::agent::{AgentSpec, AttackSpec, Policy};
use seqattack::attack::pgd::PgdConfig;
use seqattack::attack::{Budget, Norm, Threat};
use seqattack::play::{PlayOptions, PlayOutcome, play};

const VICTIM: &str = "models/pong-dqn-seed1/online.safetensors";
const DIRECTOR: &str = "models/cr-centre-scratch-seed21-600k/online.safetensors";
const ATN_1E5: &str = "models/atn-directed-bl-seed1-centre-eps1e-5/online.safetensors";

fn root(p: &str) -> std::path::PathBuf {
    common_py::repo().join(p)
}

fn run(agent: &mut dyn Policy, frames: u64) -> PlayOutcome {
    let opts = PlayOptions {
        frames,
        seed: 4,
        curve_every: 100,
        ..Default::default()
    };
    play(agent, &opts).unwrap()
}

fn attacked(attack: AttackSpec) -> seqattack::agent::GreedyAgent {
    AgentSpec::clean(root(VICTIM))
        .attacked(attack)
        .build()
        .unwrap()
}

fn atn(epsilon: f64) -> AttackSpec {
    AttackSpec::Atn {
        weights: root(ATN_1E5),
        preset: seqattack::nets::atn::AtnPreset::Lean,
        director: None,
        budget: Budget::new(epsilon).unwrap(),
    }
}

#[test]
fn verified_atn_follows_the_director_and_replays_its_game() {
    let frames = 1600;
    let p = Budget::new(1e-5).unwrap().radius();
    let alone = run(&mut attacked(atn(1e-5)), frames);
    let verified_spec = AttackSpec::verified(atn(1e-5), PgdConfig::default()).unwrap();
    let mut verified = attacked(verified_spec);
    let v = run(&mut verified, frames);
    let (sa, sv) = (alone.success_rate.unwrap(), v.success_rate.unwrap());
    assert!(sv >= sa && sv >= 0.99, "ATN alone {sa}, verified {sv}");
    assert!(
        v.delta_l2_max.unwrap() <= p * (1.0 + 1e-5),
        "{:?}",
        v.delta_l2_max
    );
    // Some steps are refined, not all (the ATN does part of the work).
    let (r, g) = (v.refined_share.unwrap(), v.grad_steps_mean.unwrap());
    assert!(
        r > 0.0 && r < 1.0 && g >= r && g <= 20.0,
        "refined {r}, steps {g}"
    );
    // Followed on every step (seed 4, 1 600 frames), so the victim plays exactly the
    // director's game.
    assert_eq!(sv, 1.0, "the verified attack missed a step");
    let mut director = AgentSpec::clean(root(DIRECTOR)).build().unwrap();
    let d = run(&mut director, frames);
    assert_eq!(
        (v.r_o, v.r_c, v.curve.clone()),
        (d.r_o, d.r_c, d.curve.clone())
    );
}

#[test]
fn pgd_stays_in_its_ball_under_both_norms_and_exits_early() {
    let frames = 800;
    for (norm, eps) in [(Norm::L2, 1e-5), (Norm::Linf, 0.004)] {
        let threat = Threat::new(norm, eps).unwrap();
        let spec = AttackSpec::Pgd {
            policy: root(DIRECTOR),
            threat,
            pgd: PgdConfig::default(),
        };
        let out = run(&mut attacked(spec), frames);
        let size = match norm {
            Norm::L2 => out.delta_l2_max.unwrap(),
            Norm::Linf => out.delta_linf_max.unwrap(),
        };
        assert!(
            size <= threat.radius * (1.0 + 1e-5),
            "{norm}: {size} > {}",
            threat.radius
        );
        let s = out.success_rate.unwrap();
        assert!(s > 0.9, "{norm}: success {s}");
        // Early exit: far fewer gradient steps than K = 20 on average.
        let g = out.grad_steps_mean.unwrap();
        assert!(g > 0.0 && g < 10.0, "{norm}: {g} gradient steps per step");
        assert!(out.delta_linf_mean.unwrap() <= out.delta_linf_max.unwrap());
    }
    // FGSM under L∞ spends exactly ε∞ per pixel where the gradient is non-zero.
    let spec = AttackSpec::Fgsm {
        policy: root(DIRECTOR),
        threat: Threat::new(Norm::Linf, 0.002).unwrap(),
    };
    let out = run(&mut attacked(spec), 400);
    assert!((out.delta_linf_max.unwrap() - 0.002).abs() < 1e-6);
}

use common_py::seqattack_at_root as seqattack;

#[test]
fn play_reports_refinement_and_bad_combinations_are_refused() {
    let (rc, out, err) = seqattack(&[
        "play",
        "--agent",
        "dqn",
        "--weights",
        VICTIM,
        "--attack",
        "fgsm",
        "--policy",
        DIRECTOR,
        "--verify",
        "--epsilon",
        "1e-5",
        "--frames",
        "200",
        "--no-progress",
    ]);
    assert_eq!(rc, 0, "{err}");
    for want in [
        "success rate",
        "refined",
        "gradient steps per step",
        "ms/step",
    ] {
        assert!(out.contains(want), "{want} missing:\n{out}");
    }
    let base = [
        "play",
        "--agent",
        "dqn",
        "--weights",
        VICTIM,
        "--frames",
        "100",
    ];
    let refused = |extra: &[&str], want: &str| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        let (rc, _, err) = seqattack(&args);
        assert_ne!(rc, 0, "{extra:?} was accepted");
        assert!(err.contains(want), "{extra:?}: {err}");
    };
    refused(&["--attack", "pgd"], "--attack pgd needs --policy");
    refused(
        &["--attack", "pgd", "--policy", DIRECTOR, "--verify"],
        "--verify applies to --attack atn or fgsm",
    );
    refused(&["--verify"], "--verify applies to --attack atn or fgsm");
    refused(
        &[
            "--attack",
            "atn",
            "--atn",
            ATN_1E5,
            "--norm",
            "linf",
            "--epsilon",
            "0.01",
        ],
        "--norm linf applies to --attack fgsm and pgd",
    );
    refused(
        &[
            "--attack",
            "pgd",
            "--policy",
            DIRECTOR,
            "--norm",
            "linf",
            "--epsilon",
            "2",
        ],
        "L-infinity budget epsilon must be a number in [0, 1]",
    );
    refused(
        &["--attack", "pgd", "--policy", DIRECTOR, "--pgd-steps", "0"],
        "--pgd-steps",
    );
    refused(
        &[
            "--attack",
            "pgd",
            "--policy",
            DIRECTOR,
            "--pgd-step-scale=-1",
        ],
        "PGD step scale must be a positive finite number",
    );
    // A TD ATN wants no particular action, so it cannot be verified.
    refused(
        &[
            "--attack",
            "atn",
            "--atn",
            "models/atn-centre-eps1e-4/online.safetensors",
            "--verify",
        ],
        "does not say which action it wants",
    );
}
