//! Property tests: safe stays safe, dominated critics change nothing, windows are
//! internally consistent, and results do not depend on the thread count.

use cqdt_relabel::episodes::returns_to_go;
use cqdt_relabel::pool::install;
use cqdt_relabel::relabel::{label_all, relabel_all, select_kappa, CtgFloor, Mode, Rule};
use cqdt_relabel::sampler::{
    build_cdf, sample_batch, validate, Batch, Index, StepData, Steps, Table, WindowMode,
};
use cqdt_relabel::windows::consistent_windows;
use proptest::prelude::*;

/// A random dataset: trajectory lengths 1..12, rewards in [-2, 5], binary costs, critics.
/// (offsets, rewards, costs, q_r, q_c).
type Data = (Vec<i64>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);

fn dataset() -> impl Strategy<Value = Data> {
    prop::collection::vec(1usize..12, 1..8).prop_flat_map(|lens| {
        let n: usize = lens.iter().sum();
        let mut offsets = vec![0i64];
        for l in &lens {
            offsets.push(offsets.last().unwrap() + *l as i64);
        }
        (
            Just(offsets),
            prop::collection::vec(-2.0f32..5.0, n),
            prop::collection::vec(prop::bool::ANY.prop_map(|b| b as u8 as f32), n),
            prop::collection::vec(-5.0f32..40.0, n),
            prop::collection::vec(-1.0f32..10.0, n),
        )
    })
}

proptest! {
    #[test]
    fn relabeled_labels_dominate_the_originals((off, r, c, qr, qc) in dataset()) {
        let rtg = returns_to_go(&r, &off).unwrap();
        let ctg = returns_to_go(&c, &off).unwrap();
        let kappa = vec![0i64; off.len() - 1];
        for mode in [Mode::Joint, Mode::Separate] {
            let out = relabel_all(&r, &c, &qr, &qc, 1, &off, &kappa, mode).unwrap();
            for i in 0..r.len() {
                prop_assert!(out.rtg[i] >= rtg[i], "mode {:?} step {}: {} < {}", mode, i, out.rtg[i], rtg[i]);
                prop_assert!(out.ctg[i] <= ctg[i], "mode {:?} step {}: {} > {}", mode, i, out.ctg[i], ctg[i]);
            }
        }
        let q = relabel_all(&r, &c, &qr, &qc, 1, &off, &kappa, Mode::RewardOnly).unwrap();
        prop_assert_eq!(q.ctg, ctg);
    }

    #[test]
    fn fused_label_all_equals_separate_passes(
        (off, r, c, qr, qc) in dataset(),
        shift in prop::collection::vec(-3.0f32..3.0, 3),
    ) {
        // Three critic rows (the data's, shifted), so κ selection picks different rows.
        let n = r.len();
        let q_r: Vec<f32> = shift.iter().flat_map(|s| qr.iter().map(move |v| v + s)).collect();
        let q_c: Vec<f32> = shift.iter().flat_map(|s| qc.iter().map(move |v| v - s)).collect();
        let rtg = returns_to_go(&r, &off).unwrap();
        let ctg = returns_to_go(&c, &off).unwrap();
        let first: Vec<f32> = (0..3)
            .flat_map(|k| off[..off.len() - 1].iter().map(move |&o| k * n + o as usize))
            .map(|i| q_c[i])
            .collect();
        let c0: Vec<f32> = off[..off.len() - 1].iter().map(|&o| ctg[o as usize]).collect();
        let kappa = select_kappa(&first, 3, &c0).unwrap();
        for mode in [Mode::Joint, Mode::Separate, Mode::RewardOnly] {
            for ctg_floor in [CtgFloor::None, CtgFloor::Zero, CtgFloor::Own] {
                let rule = Rule { mode, ctg_floor };
                let want = relabel_all(&r, &c, &q_r, &q_c, 3, &off, &kappa, rule).unwrap();
                let got = label_all(&r, &c, &q_r, &q_c, 3, &off, rule).unwrap();
                prop_assert_eq!(got.rtg(), &rtg[..]);
                prop_assert_eq!(got.ctg(), &ctg[..]);
                prop_assert_eq!(&got.kappa, &kappa);
                prop_assert_eq!(&got.relabeled(), &want);
            }
        }
    }

    #[test]
    fn ctg_floors_bound_the_labels((off, r, c, qr, qc) in dataset()) {
        // Under `own` no CTG label is below the trajectory's own cost-to-go, so with the
        // dominance property it is that cost-to-go, bit for bit; under `zero` none is
        // negative. The RTG labels still dominate the plain ones.
        let rtg = returns_to_go(&r, &off).unwrap();
        let ctg = returns_to_go(&c, &off).unwrap();
        let kappa = vec![0i64; off.len() - 1];
        for mode in [Mode::Joint, Mode::Separate] {
            let run = |ctg_floor| relabel_all(&r, &c, &qr, &qc, 1, &off, &kappa, Rule { mode, ctg_floor }).unwrap();
            let own = run(CtgFloor::Own);
            prop_assert_eq!(&own.ctg, &ctg);
            let zero = run(CtgFloor::Zero);
            for (i, &plain) in rtg.iter().enumerate() {
                prop_assert!(zero.ctg[i] >= 0.0, "mode {:?} step {}: {}", mode, i, zero.ctg[i]);
                prop_assert!(own.rtg[i] >= plain && zero.rtg[i] >= plain);
            }
        }
    }

    #[test]
    fn critics_that_never_dominate_change_nothing((off, r, c, _qr, _qc) in dataset()) {
        let n = r.len();
        let rtg = returns_to_go(&r, &off).unwrap();
        let ctg = returns_to_go(&c, &off).unwrap();
        let low = vec![-1e6f32; n];
        let high = vec![1e6f32; n];
        let kappa = vec![0i64; off.len() - 1];
        // Cost critic always worse: joint never fires.
        let out = relabel_all(&r, &c, &high, &high, 1, &off, &kappa, Mode::Joint).unwrap();
        prop_assert_eq!(&out.rtg, &rtg);
        prop_assert_eq!(&out.ctg, &ctg);
        prop_assert!(out.changed.iter().all(|&x| x == 0));
        // Both critics worse: no mode fires.
        for mode in [Mode::Joint, Mode::Separate, Mode::RewardOnly] {
            let out = relabel_all(&r, &c, &low, &high, 1, &off, &kappa, mode).unwrap();
            prop_assert_eq!(&out.rtg, &rtg);
            prop_assert_eq!(&out.ctg, &ctg);
        }
    }

    #[test]
    fn windows_are_internally_consistent((off, r, c, qr, qc) in dataset(), k in 1usize..6) {
        let kappa = vec![0i64; off.len() - 1];
        let lab = relabel_all(&r, &c, &qr, &qc, 1, &off, &kappa, Mode::Joint).unwrap();
        let starts: Vec<i64> = (0..r.len() as i64).collect();
        let (wr, wc, m) = consistent_windows(&r, &c, &lab.rtg, &lab.ctg, &off, &starts, k).unwrap();
        for (b, &s) in starts.iter().enumerate() {
            let s = s as usize;
            let n = m[b * k..(b + 1) * k].iter().filter(|&&v| v == 1.0).count();
            prop_assert!(n >= 1);
            prop_assert_eq!(wr[b * k + n - 1], lab.rtg[s + n - 1]);
            for i in 0..n - 1 {
                prop_assert_eq!(wr[b * k + i], r[s + i] + wr[b * k + i + 1]);
                prop_assert_eq!(wc[b * k + i], c[s + i] + wc[b * k + i + 1]);
            }
            for i in n..k {
                prop_assert_eq!((wr[b * k + i], m[b * k + i]), (0.0, 0.0));
            }
        }
    }

    #[test]
    fn fused_labeling_equals_its_parts((off, r, c, qr, qc) in dataset(), shift in -3.0f32..3.0) {
        let n = r.len();
        // m = 2 critic rows: the second shifted, so κ selection has a real choice.
        let q_r: Vec<f32> = qr.iter().chain(qr.iter()).copied().collect();
        let q_c: Vec<f32> = qc.iter().copied().chain(qc.iter().map(|v| v + shift)).collect();
        let fused = label_all(&r, &c, &q_r, &q_c, 2, &off, Mode::Joint).unwrap();
        let rtg = returns_to_go(&r, &off).unwrap();
        let ctg = returns_to_go(&c, &off).unwrap();
        prop_assert_eq!(fused.rtg(), &rtg[..]);
        prop_assert_eq!(fused.ctg(), &ctg[..]);
        let n_traj = off.len() - 1;
        let mut first = vec![0f32; 2 * n_traj];
        for k in 0..2 {
            for j in 0..n_traj {
                first[k * n_traj + j] = q_c[k * n + off[j] as usize];
            }
        }
        let c0: Vec<f32> = (0..n_traj).map(|j| ctg[off[j] as usize]).collect();
        let kappa = select_kappa(&first, 2, &c0).unwrap();
        prop_assert_eq!(&fused.kappa, &kappa);
        let parts = relabel_all(&r, &c, &q_r, &q_c, 2, &off, &kappa, Mode::Joint).unwrap();
        prop_assert_eq!(fused.relabeled(), parts);
    }

    #[test]
    fn results_equal_for_1_and_4_threads((off, r, c, qr, qc) in dataset()) {
        let kappa = vec![0i64; off.len() - 1];
        let one = install(1, || relabel_all(&r, &c, &qr, &qc, 1, &off, &kappa, Mode::Joint).unwrap());
        let four = install(4, || relabel_all(&r, &c, &qr, &qc, 1, &off, &kappa, Mode::Joint).unwrap());
        prop_assert_eq!(&one, &four);
        let n = r.len();
        let obs: Vec<f32> = (0..n * 3).map(|i| i as f32).collect();
        let act: Vec<f32> = (0..n).map(|i| -(i as f32)).collect();
        let n_traj = off.len() - 1;
        let source: Vec<i64> = (0..n_traj as i64).collect();
        let label_start: Vec<i64> = off[..n_traj].to_vec();
        let zeros = vec![0.0f32; n_traj];
        let steps = Steps { obs: &obs, obs_dim: 3, act: &act, act_dim: 1, rewards: &r, costs: &c,
            offsets: &off, rtg_labels: &one.rtg, ctg_labels: &one.ctg };
        let table = Table { source: &source, label_start: &label_start, delta_rtg: &zeros, delta_ctg: &zeros };
        validate(&steps, &table).unwrap();
        let weights: Vec<f64> = (0..n_traj).map(|j| (j % 3) as f64).collect();
        let cdf = build_cdf(&weights).ok();
        let gather = |threads: usize| {
            let (b, k) = (16usize, 4usize);
            let mut buf = Buffers::new(b, k, 3, 1);
            install(threads, || {
                sample_batch(&steps, &table, cdf.as_deref(), k, WindowMode::Osrl, 9, 2, buf.batch())
            })
            .unwrap();
            buf
        };
        prop_assert_eq!(gather(1), gather(4));
        // The owned index (validated once) draws exactly the same batch.
        let index = Index::new(&steps, &table, cdf.as_ref().map(|_| weights.as_slice())).unwrap();
        let data = StepData { obs: &obs, act: &act, rewards: &r, costs: &c,
            rtg_labels: &one.rtg, ctg_labels: &one.ctg };
        let (b, k) = (16usize, 4usize);
        let mut buf = Buffers::new(b, k, 3, 1);
        index.sample(&data, k, WindowMode::Osrl, 9, 2, buf.batch()).unwrap();
        prop_assert_eq!(buf, gather(1));
    }
}

#[test]
fn an_owned_index_refuses_step_arrays_of_another_shape() {
    let off = [0i64, 2, 5];
    let r = [1.0f32; 5];
    let two = [0.0f32; 10];
    let steps = Steps {
        obs: &two,
        obs_dim: 2,
        act: &r,
        act_dim: 1,
        rewards: &r,
        costs: &r,
        offsets: &off,
        rtg_labels: &r,
        ctg_labels: &r,
    };
    let (source, label_start, zeros) = ([1i64, 0], [0i64, 0], [0.0f32; 2]);
    let table = Table {
        source: &source,
        label_start: &label_start,
        delta_rtg: &zeros,
        delta_ctg: &zeros,
    };
    assert!(Index::new(&steps, &table, Some(&[1.0])).is_err()); // one weight per row
    assert!(Index::new(&steps, &table, Some(&[0.0, 0.0])).is_err()); // all zero
    let index = Index::new(&steps, &table, None).unwrap();
    assert_eq!((index.n_traj(), index.dims()), (2, (2, 1)));
    let (b, k) = (3usize, 2usize);
    let mut buf = Buffers::new(b, k, 2, 1);
    let short = [1.0f32; 4];
    let data = StepData {
        obs: &two,
        act: &r,
        rewards: &short,
        costs: &r,
        rtg_labels: &r,
        ctg_labels: &r,
    };
    let err = index
        .sample(&data, k, WindowMode::Full, 0, 0, buf.batch())
        .unwrap_err();
    assert!(err.to_string().contains("rewards"), "{err}");
    let data = StepData {
        rewards: &r,
        ..data
    };
    let mut batch = buf.batch();
    batch.episode_cost = batch.episode_cost.map(|e| &mut e[..2]);
    let err = index
        .sample(&data, k, WindowMode::Full, 0, 0, batch)
        .unwrap_err();
    assert!(err.to_string().contains("episode_cost"), "{err}");
}

#[test]
fn zero_weight_trajectories_are_never_drawn() {
    let off = [0i64, 2, 4, 6];
    let r = [1.0f32; 6];
    let obs = [0.0f32; 6];
    let act = [0.0f32; 6];
    let source = [0i64, 1, 2];
    let label_start = [0i64, 2, 4];
    let zeros = [0.0f32; 3];
    let steps = Steps {
        obs: &obs,
        obs_dim: 1,
        act: &act,
        act_dim: 1,
        rewards: &r,
        costs: &r,
        offsets: &off,
        rtg_labels: &r,
        ctg_labels: &r,
    };
    let table = Table {
        source: &source,
        label_start: &label_start,
        delta_rtg: &zeros,
        delta_ctg: &zeros,
    };
    let cdf = build_cdf(&[1.0, 0.0, 3.0]).unwrap();
    let mut seen = [0usize; 3];
    for b in 0..4000u64 {
        let (j, _) =
            cqdt_relabel::sampler::draw(&steps, &table, Some(&cdf), 2, WindowMode::Full, 5, 0, b);
        seen[j] += 1;
    }
    assert_eq!(seen[1], 0);
    assert!((800..1200).contains(&seen[0]), "{seen:?}");
    assert!(build_cdf(&[0.0, 0.0]).is_err());
    assert!(build_cdf(&[1.0, -1.0]).is_err());
    assert!(build_cdf(&[f64::NAN]).is_err());
}

/// Batch buffers of B windows of K steps (observation dim s, action dim a).
struct Buffers {
    f: [Vec<f32>; 8],
    timesteps: Vec<i64>,
}

impl Buffers {
    fn new(b: usize, k: usize, s: usize, a: usize) -> Self {
        let w = b * k;
        Buffers {
            f: [w * s, w * a, w, w, w, w, w, b].map(|n| vec![0f32; n]),
            timesteps: vec![0i64; w],
        }
    }

    fn batch(&mut self) -> Batch<'_> {
        let [states, actions, rtg, ctg, rewards, costs, mask, episode_cost] = &mut self.f;
        Batch {
            states,
            actions,
            rtg,
            ctg,
            rewards: Some(rewards),
            costs,
            timesteps: &mut self.timesteps,
            mask,
            episode_cost: Some(episode_cost),
        }
    }
}

impl PartialEq for Buffers {
    fn eq(&self, other: &Self) -> bool {
        self.f == other.f && self.timesteps == other.timesteps
    }
}

impl std::fmt::Debug for Buffers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Buffers(mask {:?})", self.f[6])
    }
}

#[test]
fn optional_buffers_change_nothing_else() {
    let off = [0i64, 3, 7, 12];
    let r: Vec<f32> = (0..12).map(|i| i as f32 * 0.5).collect();
    let obs: Vec<f32> = (0..24).map(|i| i as f32).collect();
    let steps = Steps {
        obs: &obs,
        obs_dim: 2,
        act: &r,
        act_dim: 1,
        rewards: &r,
        costs: &r,
        offsets: &off,
        rtg_labels: &r,
        ctg_labels: &r,
    };
    let (source, label_start, zeros) = ([0i64, 1, 2], [0i64, 3, 7], [0.5f32; 3]);
    let table = Table {
        source: &source,
        label_start: &label_start,
        delta_rtg: &zeros,
        delta_ctg: &zeros,
    };
    let (b, k) = (70usize, 4usize); // three groups, the last one partial
    let mut full = Buffers::new(b, k, 2, 1);
    sample_batch(
        &steps,
        &table,
        None,
        k,
        WindowMode::Osrl,
        3,
        1,
        full.batch(),
    )
    .unwrap();
    let mut lean = Buffers::new(b, k, 2, 1);
    let mut batch = lean.batch();
    batch.rewards = None;
    batch.episode_cost = None;
    sample_batch(&steps, &table, None, k, WindowMode::Osrl, 3, 1, batch).unwrap();
    for i in [0, 1, 2, 3, 5, 6] {
        assert_eq!(full.f[i], lean.f[i], "buffer {i}");
    }
    assert_eq!(full.timesteps, lean.timesteps);
    assert!(lean.f[4].iter().all(|&x| x == 0.0) && lean.f[7].iter().all(|&x| x == 0.0));
    assert!(full.f[7].iter().any(|&x| x != 0.0)); // the full run did write episode_cost
}

/// The δ-band draw by brute force: the candidates sorted by (−R, index), the ⌊u·n⌋-th.
fn near_pick_reference(r: &[f32], c: &[f32], kappa: f64, u: f64, delta: f64) -> Option<usize> {
    let pf = (0..r.len())
        .filter(|&i| c[i] as f64 <= kappa)
        .map(|i| r[i] as f64)
        .fold(None, |a: Option<f64>, v| Some(a.map_or(v, |a| a.max(v))))?;
    let mut cand: Vec<usize> = (0..r.len())
        .filter(|&i| c[i] as f64 <= kappa && r[i] as f64 >= pf - delta)
        .collect();
    cand.sort_by(|&a, &b| r[b].total_cmp(&r[a]).then(a.cmp(&b)));
    let k = ((u * cand.len() as f64) as usize).min(cand.len() - 1);
    Some(cand[k])
}

proptest! {
    #[test]
    fn near_frontier_pick_equals_brute_force(
        rc in prop::collection::vec((0u8..12, 0u8..6), 1..40),
        q in prop::collection::vec((-1.0f64..7.0, 0.0f64..1.0), 0..60),
        delta in prop_oneof![Just(0.0f64), 0.0f64..6.0],
    ) {
        // Small integer returns and costs: ties on both axes are common.
        let r: Vec<f32> = rc.iter().map(|p| p.0 as f32).collect();
        let c: Vec<f32> = rc.iter().map(|p| p.1 as f32).collect();
        let (kappas, u): (Vec<f64>, Vec<f64>) = q.into_iter().unzip();
        let got = cqdt_relabel::near_pf::near_frontier_pick(&r, &c, &kappas, &u, delta).unwrap();
        let want: Vec<Option<usize>> = kappas.iter().zip(&u)
            .map(|(&k, &u)| near_pick_reference(&r, &c, k, u, delta)).collect();
        prop_assert_eq!(got, want);
    }

    #[test]
    fn near_augmentation_is_thread_count_independent(
        rc in prop::collection::vec((0.0f32..10.0, 0.0f32..5.0), 1..30), n in 0usize..300,
    ) {
        let (r, c): (Vec<f32>, Vec<f32>) = rc.into_iter().unzip();
        let go = |t| install(t, || cqdt_relabel::near_pf::augment_near(&r, &c, n, 1.5, 3).unwrap());
        prop_assert_eq!(go(1), go(4));
    }
}
