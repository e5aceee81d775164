//! Test support for the report's tests: conditions as the report reads them back from disk.

/// An evaluated condition as read back from disk, for report and figure tests: `agents`
/// with their (seed-averaged) curves, the band over them, every other field default.
pub fn loaded_condition(
    family: &str,
    group: &str,
    epsilon: f64,
    agents: Vec<(String, seqattack_eval::eval::aggregate::Curve)>,
) -> seqattack_eval::eval::LoadedCondition {
    let attack = if group == "victim" {
        seqattack_eval::eval::AttackKind::None
    } else {
        seqattack_eval::eval::AttackKind::Atn
    };
    let curves: Vec<_> = agents.iter().map(|a| a.1.clone()).collect();
    seqattack_eval::eval::LoadedCondition {
        result: seqattack_eval::eval::ConditionResult {
            condition: seqattack_eval::eval::Condition {
                name: format!("{group}-{family}-{epsilon}"),
                group: group.into(),
                family: family.into(),
                attack,
                epsilon,
                atn_preset: seqattack_nets::atn::AtnPreset::Lean,
                norm: Default::default(),
                verify: false,
                transfer: false,
                pgd: Default::default(),
                baseline: None,
                pinned: Default::default(),
                agents: vec![],
            },
            protocol: seqattack_eval::eval::Protocol::default(),
            sha256: Default::default(),
            seeds: vec![],
            summary: seqattack_eval::eval::ConditionSummary::default(),
            seqattack_version: String::new(),
        },
        curves: seqattack_eval::eval::ConditionCurves {
            band: seqattack_eval::eval::aggregate::band(&curves),
            agents,
        },
    }
}
