//! Hand-worked known answers for each algorithm of the core.

use cqdt_relabel::episodes::{discounted_returns_to_go, episode_offsets, returns_to_go, Tail};
use cqdt_relabel::error::Error;
use cqdt_relabel::near_pf::{augment_near, near_frontier_pick};
use cqdt_relabel::osrl_pf::{pareto_set, polyfit, polyval};
use cqdt_relabel::pareto::{augment_paper, pareto_frontier, Frontier};
use cqdt_relabel::relabel::{relabel_all, select_kappa, CtgFloor, Mode, Rule};
use cqdt_relabel::windows::consistent_windows;

#[test]
fn offsets_and_returns_to_go() {
    let term = [false, false, true, false, false];
    let tout = [false, false, false, false, true];
    let (off, dropped) = episode_offsets(&term, &tout, Tail::Error).unwrap();
    assert_eq!((off.clone(), dropped), (vec![0, 3, 5], 0));
    let rtg = returns_to_go(&[1.0, 2.0, 3.0, 4.0, 5.0], &off).unwrap();
    assert_eq!(rtg, vec![6.0, 5.0, 3.0, 9.0, 5.0]);
}

#[test]
fn missing_final_flag_is_an_error_or_dropped() {
    let term = [false, true, false];
    let tout = [false, false, false];
    let err = episode_offsets(&term, &tout, Tail::Error).unwrap_err();
    assert_eq!(
        err,
        Error::MissingTerminal {
            n_tail: 1,
            first_index: 2
        }
    );
    assert_eq!(
        episode_offsets(&term, &tout, Tail::Drop).unwrap(),
        (vec![0, 2], 1)
    );
    assert!(matches!(
        episode_offsets(&[], &[], Tail::Error),
        Err(Error::Empty { .. })
    ));
}

/// r = [1,2,3], c = [1,0,1]; critics at t=1: (10, 0), at t=2: (4, 5).
/// Joint: t=2 fails the cost test (5 > C'[2] = 1), t=1 passes: R'[0] = 1 + 10, C'[0] = 1 + 0.
/// Separate: t=2 takes the reward only (4 ≥ 3): R'[1] = 6. QDT: rewards as separate, CTG plain.
#[test]
fn algorithm2_joint_separate_reward_only() {
    let r = [1.0, 2.0, 3.0];
    let c = [1.0, 0.0, 1.0];
    let qr = [0.0, 10.0, 4.0];
    let qc = [0.0, 0.0, 5.0];
    let run = |mode| relabel_all(&r, &c, &qr, &qc, 1, &[0, 3], &[0], mode).unwrap();
    let j = run(Mode::Joint);
    assert_eq!(
        (j.rtg, j.ctg, j.changed),
        (vec![11.0, 5.0, 3.0], vec![1.0, 1.0, 1.0], vec![1])
    );
    let s = run(Mode::Separate);
    assert_eq!(
        (s.rtg, s.ctg, s.changed),
        (vec![11.0, 6.0, 3.0], vec![1.0, 1.0, 1.0], vec![2])
    );
    let q = run(Mode::RewardOnly);
    assert_eq!(
        (q.rtg, q.ctg, q.changed),
        (vec![11.0, 6.0, 3.0], vec![2.0, 1.0, 1.0], vec![2])
    );
}

/// The same trajectory with a cost critic of −3 at t=1 (biased low, as CPQ's is).
/// Plain CTG: [2, 1, 1]. t=2 fails the cost test under every floor (5 > 1).
/// t=1: none writes C'[0] = 1 + (−3) = −2; zero counts Q_c as 0, C'[0] = 1; own counts it
/// as the trajectory's own cost-to-go at s_1 (0 + 1 = 1), C'[0] = 2, the plain label.
/// The RTG is raised to 11 under all three: the reward critic passes its test each time.
#[test]
fn algorithm2_ctg_floors() {
    let r = [1.0, 2.0, 3.0];
    let c = [1.0, 0.0, 1.0];
    let qr = [0.0, 10.0, 4.0];
    let qc = [0.0, -3.0, 5.0];
    let run = |ctg_floor| {
        let rule = Rule {
            mode: Mode::Joint,
            ctg_floor,
        };
        relabel_all(&r, &c, &qr, &qc, 1, &[0, 3], &[0], rule).unwrap()
    };
    let none = run(CtgFloor::None);
    assert_eq!(
        (none.rtg, none.ctg),
        (vec![11.0, 5.0, 3.0], vec![-2.0, 1.0, 1.0])
    );
    let zero = run(CtgFloor::Zero);
    assert_eq!(
        (zero.rtg, zero.ctg),
        (vec![11.0, 5.0, 3.0], vec![1.0, 1.0, 1.0])
    );
    let own = run(CtgFloor::Own);
    assert_eq!(
        (own.rtg, own.ctg, own.changed),
        (vec![11.0, 5.0, 3.0], vec![2.0, 1.0, 1.0], vec![1])
    );
    // A bare Mode is the published rule.
    assert_eq!(
        relabel_all(&r, &c, &qr, &qc, 1, &[0, 3], &[0], Mode::Joint).unwrap(),
        run(CtgFloor::None)
    );
    assert!(matches!(
        CtgFloor::parse("below"),
        Err(Error::InvalidOption {
            name: "ctg_floor",
            ..
        })
    ));
}

#[test]
fn relabel_uses_each_trajectorys_chosen_row() {
    // Two trajectories of length 2, two critic rows; trajectory 1 uses row 1.
    let r = [1.0, 1.0, 1.0, 1.0];
    let c = [0.0, 1.0, 0.0, 1.0];
    let q_r = [0.0, 0.0, 0.0, 0.0, /* row 1 */ 0.0, 0.0, 0.0, 9.0];
    let q_c = [0.0, 9.0, 0.0, 9.0, /* row 1 */ 0.0, 0.0, 0.0, 0.5];
    let out = relabel_all(&r, &c, &q_r, &q_c, 2, &[0, 2, 4], &[0, 1], Mode::Joint).unwrap();
    assert_eq!(out.rtg, vec![2.0, 1.0, 10.0, 1.0]);
    assert_eq!(out.ctg, vec![1.0, 1.0, 0.5, 1.0]);
    assert_eq!(out.changed, vec![0, 1]);
}

#[test]
fn kappa_selection_and_ties() {
    // m = 2 rows × 2 trajectories; trajectory 1 is a tie (|5−4| = |3−4|) → lowest index.
    let q = [1.0, 5.0, 3.0, 3.0];
    assert_eq!(select_kappa(&q, 2, &[2.9, 4.0]).unwrap(), vec![1, 0]);
}

#[test]
fn pareto_frontier_queries() {
    let returns = [5.0, 3.0, 8.0, 7.0];
    let costs = [2.0, 1.0, 5.0, 5.0];
    let (v, i) = pareto_frontier(&returns, &costs, &[0.0, 1.0, 2.0, 4.9, 5.0, 100.0]).unwrap();
    assert_eq!(v, vec![f64::NEG_INFINITY, 3.0, 5.0, 5.0, 8.0, 8.0]);
    assert_eq!(i, vec![-1, 1, 0, 0, 2, 2]);
    assert_eq!(
        Frontier::new(&returns, &costs).unwrap().cost_range(),
        (1.0, 5.0)
    );
}

#[test]
fn paper_augmentation_targets_lie_above_the_frontier() {
    let returns = [5.0, 3.0, 8.0, 7.0, 1.0];
    let costs = [2.0, 1.0, 5.0, 5.0, 0.5];
    let f = Frontier::new(&returns, &costs).unwrap();
    let aug = augment_paper(&returns, &costs, 500, 3).unwrap();
    assert_eq!(aug.len(), 500);
    for a in &aug {
        let (pf, idx) = f.query(a.target_cost).unwrap();
        assert!((0.5..=5.0).contains(&a.target_cost));
        assert!(a.target_return >= pf && a.target_return <= 8.0);
        assert_eq!(
            a.source, idx,
            "source is the safe Pareto trajectory for the drawn cost"
        );
        assert!(costs[a.source] as f64 <= a.target_cost);
    }
    assert_eq!(aug, augment_paper(&returns, &costs, 500, 3).unwrap());
    assert_ne!(aug, augment_paper(&returns, &costs, 500, 4).unwrap());
}

#[test]
fn consistent_windows_known_answer() {
    // One trajectory r = [1,2,3,4] with relabeled labels [20, 9, 7, 4].
    let r = [1.0, 2.0, 3.0, 4.0];
    let c = [0.0, 1.0, 0.0, 1.0];
    let rtg = [20.0, 9.0, 7.0, 4.0];
    let ctg = [5.0, 3.0, 1.0, 1.0];
    let (wr, wc, m) = consistent_windows(&r, &c, &rtg, &ctg, &[0, 4], &[1, 3], 2).unwrap();
    assert_eq!(wr, vec![9.0, 7.0, 4.0, 0.0]);
    assert_eq!(wc, vec![2.0, 1.0, 1.0, 0.0]);
    assert_eq!(m, vec![1.0, 1.0, 1.0, 0.0]);
    assert!(consistent_windows(&r, &c, &rtg, &ctg, &[0, 4], &[0], 0).is_err());
    assert!(consistent_windows(&r, &c, &rtg, &ctg, &[0, 4], &[4], 2).is_err());
}

#[test]
fn pareto_set_keeps_duplicates_and_drops_dominated() {
    let r = [5.0, 5.0, 4.0, 9.0, 9.0, 1.0];
    let c = [1.0, 1.0, 1.0, 3.0, 4.0, 0.0];
    assert_eq!(pareto_set(&r, &c), vec![0, 1, 3, 5]);
}

#[test]
fn polyfit_recovers_a_quadratic() {
    let x: Vec<f64> = (0..20).map(|i| i as f64 * 5.0).collect();
    let y: Vec<f64> = x.iter().map(|&v| 2.0 * v * v - 3.0 * v + 1.0).collect();
    let coef = polyfit(&x, &y, 2);
    for (got, want) in coef.iter().zip([2.0, -3.0, 1.0]) {
        assert!((got - want).abs() < 1e-6, "{coef:?}");
    }
    assert!((polyval(&coef, 7.0) - 78.0).abs() < 1e-6);
    // Too few points: the degree drops to len − 1 (here a line through two points).
    let line = polyfit(&[0.0, 1.0], &[1.0, 3.0], 4);
    assert_eq!(line.len(), 2);
    assert!((line[0] - 2.0).abs() < 1e-9 && (line[1] - 1.0).abs() < 1e-9);
}

#[test]
fn label_all_names_non_finite_inputs_with_one_critic_row() {
    use cqdt_relabel::relabel::label_all;
    let r = [1.0, 2.0, 3.0, 4.0];
    let c = [0.0, 1.0, 0.0, 1.0];
    let off = [0i64, 2, 4];
    // Every field, every position (first steps included), NaN and both infinities.
    for field in ["rewards", "costs", "q_r", "q_c"] {
        for idx in 0..4 {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let (mut rr, mut cc, mut qr, mut qc) = (r, c, [0.0f32; 4], [0.0f32; 4]);
                let target = match field {
                    "rewards" => &mut rr,
                    "costs" => &mut cc,
                    "q_r" => &mut qr,
                    _ => &mut qc,
                };
                target[idx] = bad;
                let err = label_all(&rr, &cc, &qr, &qc, 1, &off, Mode::Joint).unwrap_err();
                assert_eq!(
                    err,
                    Error::NonFinite { field, index: idx },
                    "{field}[{idx}]"
                );
            }
        }
    }
    // Two bad fields: the error names the first in the order rewards, costs, q_c, q_r.
    let mut rr = r;
    rr[3] = f32::NAN;
    let qc = [0.0, f32::NAN, 0.0, 0.0];
    let err = label_all(&rr, &c, &[0.0; 4], &qc, 1, &off, Mode::Joint).unwrap_err();
    assert_eq!(
        err,
        Error::NonFinite {
            field: "rewards",
            index: 3
        }
    );
}

#[test]
fn label_all_checks_critic_rows_that_no_trajectory_selects() {
    use cqdt_relabel::relabel::label_all;
    let r = [1.0, 2.0, 3.0, 4.0];
    let c = [0.0, 1.0, 0.0, 1.0];
    let off = [0i64, 2, 4];
    // Row 0 (Q_c = C_0 at each start) is chosen by both trajectories; row 1 never is.
    let mut qc = [1.0, 0.0, 1.0, 0.0, 50.0, 50.0, 50.0, 50.0];
    let qr = [0.0f32; 8];
    qc[6] = f32::INFINITY;
    let err = label_all(&r, &c, &qr, &qc, 2, &off, Mode::Joint).unwrap_err();
    assert_eq!(
        err,
        Error::NonFinite {
            field: "q_c",
            index: 6
        }
    );
    let mut qr = qr;
    qr[5] = f32::NAN;
    let err = label_all(
        &r,
        &c,
        &qr,
        &[1.0, 0.0, 1.0, 0.0, 50.0, 50.0, 50.0, 50.0],
        2,
        &off,
        Mode::Joint,
    )
    .unwrap_err();
    assert_eq!(
        err,
        Error::NonFinite {
            field: "q_r",
            index: 5
        }
    );
}

#[test]
fn oversized_requests_are_errors_before_any_allocation() {
    use cqdt_relabel::pareto::MAX_SAMPLES;
    use cqdt_relabel::windows::{MAX_K, MAX_WINDOW_ELEMENTS};
    let one = [1.0f32];
    let (offsets, start) = ([0i64, 1], [0i64]);
    for k in [MAX_K + 1, usize::MAX] {
        let err = consistent_windows(&one, &one, &one, &one, &offsets, &start, k).unwrap_err();
        assert!(matches!(
            err,
            Error::InvalidOption {
                name: "K (context_len)",
                ..
            }
        ));
    }
    assert!(consistent_windows(&one, &one, &one, &one, &offsets, &start, MAX_K).is_ok());
    let starts = vec![0i64; MAX_WINDOW_ELEMENTS / MAX_K + 1];
    let err = consistent_windows(&one, &one, &one, &one, &offsets, &starts, MAX_K).unwrap_err();
    assert!(matches!(
        err,
        Error::InvalidOption {
            name: "batch size x K",
            ..
        }
    ));
    for n in [MAX_SAMPLES + 1, usize::MAX] {
        let err = augment_paper(&[1.0, 2.0], &[0.0, 1.0], n, 0).unwrap_err();
        assert!(matches!(
            err,
            Error::InvalidOption {
                name: "pf_samples",
                ..
            }
        ));
    }
}

#[test]
fn osrl_augmentation_refuses_a_share_it_cannot_allocate() {
    use cqdt_relabel::osrl_pf::{augment_osrl, OsrlOptions};
    // 3000 points on a 30 x 100 lattice, so every grid bin of the filter has > 2 members.
    let (returns, costs): (Vec<f32>, Vec<f32>) = (0..3000)
        .map(|i| ((i % 100) as f32 * 5.0, (i / 100) as f32 * 3.0))
        .unzip();
    let opts = |share: f64| OsrlOptions {
        deg: 4,
        max_rew_decrease: 100.0,
        beta: 1.0,
        augment_percent: share,
        max_reward: 600.0,
        min_reward: 1.0,
    };
    let fine = augment_osrl(&returns, &costs, opts(0.2), 7).expect("a 0.2 share runs");
    assert_eq!(fine.augments.len(), (0.2 * fine.n_filtered as f64) as usize);
    assert!(!fine.augments.is_empty());
    for share in [f64::INFINITY, f64::NAN, -0.1, 1e12] {
        let err = augment_osrl(&returns, &costs, opts(share), 7).unwrap_err();
        assert!(
            err.to_string().contains("augment_percent"),
            "{share}: {err}"
        );
    }
    let mut bad_beta = opts(0.2);
    bad_beta.beta = f64::INFINITY;
    assert!(augment_osrl(&returns, &costs, bad_beta, 7).is_err());
}

#[test]
fn near_frontier_pick_known_answer() {
    // Costs 0.5, 1, 2, 5, 5; returns 1, 3, 5, 7, 8. By return: [4, 3, 2, 1, 0].
    let returns = [5.0, 3.0, 8.0, 7.0, 1.0];
    let costs = [2.0, 1.0, 5.0, 5.0, 0.5];
    let kappas = [0.1, 1.0, 2.5, 2.5, 2.5, 6.0, 6.0];
    let u = [0.0, 0.9, 0.0, 0.5, 0.99, 0.0, 0.6];
    // κ = 1: PF 3, band R ≥ 0 → {1 (3), 4 (1)}; u 0.9 → the second by return: 4.
    // κ = 2.5: PF 5, band R ≥ 2 → {0, 1}; u 0, 0.5, 0.99 → 0, 1, 1.
    // κ = 6: PF 8, band R ≥ 6 → {2, 3}; u 0, 0.6 → 2, 3.
    let got = near_frontier_pick(&returns, &costs, &kappas, &u, 2.0).unwrap();
    let want = [None, Some(4), Some(0), Some(1), Some(1), Some(2), Some(3)];
    assert_eq!(got, want);
    // δ = 0 is the listing's argmax.
    let got = near_frontier_pick(&returns, &costs, &kappas, &u, 0.0).unwrap();
    assert_eq!(
        got,
        [None, Some(1), Some(0), Some(0), Some(0), Some(2), Some(2)]
    );
}

#[test]
fn near_augmentation_with_zero_delta_is_the_listing() {
    // κ ~ U(0.5, 5) never reaches the cost-5 pair; trajectory 5 (cost 3, return 4) is
    // under the frontier, so only the band reaches it.
    let returns = [5.0, 3.0, 8.0, 7.0, 1.0, 4.0];
    let costs = [2.0, 1.0, 5.0, 5.0, 0.5, 3.0];
    assert_eq!(
        augment_near(&returns, &costs, 400, 0.0, 7).unwrap(),
        augment_paper(&returns, &costs, 400, 7).unwrap()
    );
    let wide = augment_near(&returns, &costs, 400, 10.0, 7).unwrap();
    let paper = augment_paper(&returns, &costs, 400, 7).unwrap();
    let distinct = |a: &[cqdt_relabel::pareto::Augment]| {
        let mut s: Vec<usize> = a.iter().map(|x| x.source).collect();
        s.sort();
        s.dedup();
        s.len()
    };
    assert_eq!(distinct(&paper), 3);
    assert_eq!(distinct(&wide), 4, "the band reaches every cost below 5");
    for (w, p) in wide.iter().zip(&paper) {
        assert_eq!(
            (w.target_return, w.target_cost),
            (p.target_return, p.target_cost)
        );
        assert!(costs[w.source] as f64 <= w.target_cost);
    }
}

#[test]
fn near_frontier_pick_refuses_bad_options() {
    let (r, c) = ([1.0, 2.0], [0.0, 1.0]);
    for delta in [-1.0, f64::NAN, f64::INFINITY] {
        let err = near_frontier_pick(&r, &c, &[1.0], &[0.5], delta).unwrap_err();
        assert!(
            matches!(
                err,
                Error::InvalidOption {
                    name: "pf_options",
                    ..
                }
            ),
            "{delta}"
        );
    }
    let err = near_frontier_pick(&r, &c, &[1.0], &[1.0], 0.0).unwrap_err();
    assert!(matches!(err, Error::InvalidOption { name: "u", .. }));
    let err = near_frontier_pick(&r, &c, &[f64::NAN], &[0.5], 0.0).unwrap_err();
    assert!(matches!(
        err,
        Error::NonFinite {
            field: "kappas",
            index: 0
        }
    ));
    assert!(near_frontier_pick(&r, &c, &[1.0, 2.0], &[0.5], 0.0).is_err());
}

#[test]
fn discounted_returns_to_go_known_answer() {
    // Trajectories [1, 0, 2] and [4]; γ = 0.5: [1 + 0.5·(0 + 0.5·2), 0 + 0.5·2, 2], [4].
    let got = discounted_returns_to_go(&[1.0, 0.0, 2.0, 4.0], &[0, 3, 4], 0.5).unwrap();
    assert_eq!(got, vec![1.5, 1.0, 2.0, 4.0]);
    let plain = discounted_returns_to_go(&[1.0, 2.0, 3.0], &[0, 3], 1.0).unwrap();
    assert_eq!(plain, vec![6.0, 5.0, 3.0]);
    for g in [0.0, -0.5, 1.5, f64::NAN] {
        let err = discounted_returns_to_go(&[1.0], &[0, 1], g).unwrap_err();
        assert!(
            matches!(err, Error::InvalidOption { name: "gamma", .. }),
            "{g}"
        );
    }
}
