//! Algorithm 2 (joint backward relabeling), its Ablation-1 variant (separate), the QDT
//! reward-only variant, the optional floor under the cost critic (a named deviation), and
//! Algorithm 1's κ selection.

use rayon::prelude::*;

use crate::alloc::zeroed_f32;
use crate::episodes::{split_mut, validate_offsets};
use crate::error::{check_finite, check_len, Error, Result};
pub use crate::label::{label_all, Labeled};

/// How the critic values may replace the returns of the trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Algorithm 2: replace RTG and CTG together, only when the critics are better on both.
    Joint,
    /// Ablation 1 (Appendix C.1): test and replace reward and cost independently.
    Separate,
    /// QDT: relabel the RTG only; the CTG stays the plain suffix sum.
    RewardOnly,
}

impl Mode {
    /// Parse "joint" / "separate" / "reward_only".
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "joint" => Ok(Mode::Joint),
            "separate" => Ok(Mode::Separate),
            "reward_only" => Ok(Mode::RewardOnly),
            other => Err(Error::InvalidOption {
                name: "mode",
                reason: format!("expected joint, separate or reward_only, got {other:?}"),
            }),
        }
    }
}

/// How low the cost critic's Q_c(s_t, a_t) may count when Algorithm 2 compares and writes
/// it. A cost critic that is biased low (CPQ's is, on the bullet tasks: docs/critics.md)
/// makes the joint rule write CTG labels that no policy achieves; a floor keeps them honest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CtgFloor {
    /// Algorithm 2 as published: Q_c as the critic gives it.
    #[default]
    None,
    /// max(Q_c, 0): a cost-to-go is never negative.
    Zero,
    /// max(Q_c, C_t), C_t the trajectory's own cost-to-go at s_t: a label never claims a
    /// cost below what the data paid from there, so the rule can raise the RTG at the cost
    /// the trajectory really had, and lower the CTG only towards it.
    Own,
}

impl CtgFloor {
    /// Parse "none" / "zero" / "own".
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "none" => Ok(CtgFloor::None),
            "zero" => Ok(CtgFloor::Zero),
            "own" => Ok(CtgFloor::Own),
            other => Err(Error::InvalidOption {
                name: "ctg_floor",
                reason: format!("expected none, zero or own, got {other:?}"),
            }),
        }
    }

    /// The tag of the monomorphic loops (`FLOOR`: 0 none, 1 zero, 2 own).
    pub(crate) fn tag(self) -> u8 {
        match self {
            CtgFloor::None => 0,
            CtgFloor::Zero => 1,
            CtgFloor::Own => 2,
        }
    }
}

/// Q_c under floor number `FLOOR` ([`CtgFloor::tag`]) at a step whose own cost-to-go is
/// `own_ctg`. The floor is a compile-time tag, like the mode: with `FLOOR = 0` this is
/// `q_c` itself and the published rule compiles to the loop it always was (a runtime
/// floor measured 13-15% slower over the whole label pass at 4M steps).
#[inline(always)]
pub(crate) fn floored<const FLOOR: u8>(q_c: f32, own_ctg: f32) -> f32 {
    match FLOOR {
        0 => q_c,
        1 => q_c.max(0.0),
        _ => q_c.max(own_ctg),
    }
}

/// A relabeling rule: which labels the critics may replace (`mode`) and how low the cost
/// critic may count (`ctg_floor`). A bare [`Mode`] is the published rule (no floor).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rule {
    pub mode: Mode,
    pub ctg_floor: CtgFloor,
}

impl From<Mode> for Rule {
    fn from(mode: Mode) -> Self {
        Rule {
            mode,
            ctg_floor: CtgFloor::None,
        }
    }
}

/// The instance `f::<MODE, FLOOR>` of a loop generic over the rule's mode and floor
/// numbers: one monomorphic loop per rule, so neither test is inside it.
macro_rules! monomorphic {
    ($rule:expr, $f:ident) => {{
        use $crate::relabel::Mode as M;
        let rule: $crate::relabel::Rule = $rule;
        match (rule.mode, rule.ctg_floor.tag()) {
            (M::Joint, 0) => $f::<0, 0>,
            (M::Joint, 1) => $f::<0, 1>,
            (M::Joint, _) => $f::<0, 2>,
            (M::Separate, 0) => $f::<1, 0>,
            (M::Separate, 1) => $f::<1, 1>,
            (M::Separate, _) => $f::<1, 2>,
            (M::RewardOnly, 0) => $f::<2, 0>,
            (M::RewardOnly, 1) => $f::<2, 1>,
            (M::RewardOnly, _) => $f::<2, 2>,
        }
    }};
}
pub(crate) use monomorphic;

/// Relabel one trajectory of length T (0-based). `qr[t]`, `qc[t]` are the chosen critics'
/// Q(s_t, a_t) in RTG units. Starting from R'[T] = C'[T] = 0, for t = T … 1:
/// R'[t-1] = r[t-1] + R'[t], C'[t-1] = c[t-1] + C'[t]; then, for t < T, the critic branch
/// (Mode) may replace them with r[t-1] + qr[t], c[t-1] + qc'[t], where
/// qc'[t] = max(qc[t], floor) is the cost critic under the rule's [`CtgFloor`].
/// Returns the number of steps whose label the critic branch changed.
pub fn relabel_trajectory(
    r: &[f32],
    c: &[f32],
    qr: &[f32],
    qc: &[f32],
    rule: impl Into<Rule>,
    out_r: &mut [f32],
    out_c: &mut [f32],
) -> usize {
    let run = monomorphic!(rule.into(), relabel_loop);
    run(r, c, qr, qc, out_r, out_c)
}

/// `cond ? a : b` through bit masks. The conditions depend on critic noise, so a branch
/// would mispredict about half the time; this keeps the loop on its dependency chain
/// (measured 5x faster than the branchy form on noisy critics).
#[inline(always)]
fn select(cond: bool, a: f32, b: f32) -> f32 {
    let m = u32::from(cond).wrapping_neg();
    f32::from_bits((a.to_bits() & m) | (b.to_bits() & !m))
}

/// One step of Algorithm 2 for `Mode` number `MODE` (0 joint, 1 separate, 2 reward-only):
/// from the labels at t (`next_*`), the step's reward and cost at t − 1 and the critic
/// values at s_t (`vc` already under the rule's floor, [`floored`]), the labels at t − 1
/// and whether the critic branch changed them.
#[inline(always)]
pub(crate) fn relabel_step<const MODE: u8>(
    r: f32,
    c: f32,
    vr: f32,
    vc: f32,
    next_r: f32,
    next_c: f32,
) -> (f32, f32, bool) {
    let better_r = vr >= next_r;
    let better_c = vc <= next_c;
    let (use_r, use_c) = match MODE {
        0 => (better_r & better_c, better_r & better_c),
        1 => (better_r, better_c),
        _ => (better_r, false),
    };
    let changed = (use_r & (vr > next_r)) | (use_c & (vc < next_c));
    (
        r + select(use_r, vr, next_r),
        c + select(use_c, vc, next_c),
        changed,
    )
}

#[inline(always)]
fn relabel_loop<const MODE: u8, const FLOOR: u8>(
    r: &[f32],
    c: &[f32],
    qr: &[f32],
    qc: &[f32],
    out_r: &mut [f32],
    out_c: &mut [f32],
) -> usize {
    let t_len = r.len();
    if t_len == 0 {
        return 0;
    }
    let (r, c, qr, qc) = (&r[..t_len], &c[..t_len], &qr[..t_len], &qc[..t_len]);
    let (out_r, out_c) = (&mut out_r[..t_len], &mut out_c[..t_len]);
    // t = T: no critic value after the last step.
    let (mut next_r, mut next_c) = (r[t_len - 1], c[t_len - 1]);
    out_r[t_len - 1] = next_r;
    out_c[t_len - 1] = next_c;
    // The trajectory's own cost-to-go at s_t, summed back to front as `returns_to_go` does.
    let mut own_c = c[t_len - 1];
    let mut changed = 0usize;
    for i in (0..t_len - 1).rev() {
        // i = t − 1; the critic values are those at s_t, t = i + 1.
        let vc = floored::<FLOOR>(qc[i + 1], own_c);
        let (new_r, new_c, hit) = relabel_step::<MODE>(r[i], c[i], qr[i + 1], vc, next_r, next_c);
        own_c += c[i];
        changed += usize::from(hit);
        out_r[i] = new_r;
        out_c[i] = new_c;
        next_r = new_r;
        next_c = new_c;
    }
    changed
}

/// Output of [`relabel_all`].
#[derive(Debug, Clone, PartialEq)]
pub struct Relabeled {
    /// Relabeled RTG per step.
    pub rtg: Vec<f32>,
    /// Relabeled CTG per step.
    pub ctg: Vec<f32>,
    /// Steps changed by the critic branch, per trajectory.
    pub changed: Vec<i64>,
}

/// Relabel every trajectory with the critic row `kappa[j]` of the `[m, N]` row-major
/// critic matrices `q_r`, `q_c`, under `rule` (a [`Mode`], or a [`Rule`] with a floor).
pub fn relabel_all(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    m: usize,
    offsets: &[i64],
    kappa: &[i64],
    rule: impl Into<Rule>,
) -> Result<Relabeled> {
    check_inputs(rewards, costs, q_r, q_c, m, offsets)?;
    let n_traj = offsets.len() - 1;
    check_len("kappa index (one per trajectory)", n_traj, kappa.len())?;
    if let Some(j) = kappa.iter().position(|&k| k < 0 || k as usize >= m) {
        return Err(Error::InvalidOption {
            name: "kappa index",
            reason: format!("trajectory {j}: index {} outside 0..{m}", kappa[j]),
        });
    }
    Ok(relabel_checked(
        rewards,
        costs,
        q_r,
        q_c,
        offsets,
        kappa,
        rule.into(),
    ))
}

/// Shapes, offsets and finiteness of everything the relabel passes read, checked once.
pub(crate) fn check_inputs(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    m: usize,
    offsets: &[i64],
) -> Result<()> {
    let n = rewards.len();
    check_len("costs", n, costs.len())?;
    validate_offsets(offsets, n)?;
    if m == 0 {
        return Err(Error::InvalidOption {
            name: "q_r",
            reason: "needs at least one critic row (m >= 1)".into(),
        });
    }
    check_len("q_r (m * N)", m * n, q_r.len())?;
    check_len("q_c (m * N)", m * n, q_c.len())?;
    for (name, values) in [
        ("rewards", rewards),
        ("costs", costs),
        ("q_c", q_c),
        ("q_r", q_r),
    ] {
        check_finite(name, values)?;
    }
    Ok(())
}

/// Algorithm 2 over every trajectory; inputs already passed [`check_inputs`] and `kappa`
/// indexes valid rows.
fn relabel_checked(
    rewards: &[f32],
    costs: &[f32],
    q_r: &[f32],
    q_c: &[f32],
    offsets: &[i64],
    kappa: &[i64],
    rule: Rule,
) -> Relabeled {
    let n = rewards.len();
    let mut rtg = zeroed_f32(n);
    let mut ctg = zeroed_f32(n);
    let changed: Vec<i64> = split_mut(&mut rtg, offsets)
        .into_par_iter()
        .zip(split_mut(&mut ctg, offsets))
        .enumerate()
        .map(|(j, (o_r, o_c))| {
            let (a, b) = (offsets[j] as usize, offsets[j + 1] as usize);
            let row = kappa[j] as usize * n;
            relabel_trajectory(
                &rewards[a..b],
                &costs[a..b],
                &q_r[row + a..row + b],
                &q_c[row + a..row + b],
                rule,
                o_r,
                o_c,
            ) as i64
        })
        .collect();
    Relabeled { rtg, ctg, changed }
}

/// Algorithm 1 line 8: per trajectory j, the critic row k minimising
/// |q_c_first[k, j] − cost_returns[j]|; ties go to the lowest k.
pub fn select_kappa(q_c_first: &[f32], m: usize, cost_returns: &[f32]) -> Result<Vec<i64>> {
    let n_traj = cost_returns.len();
    if m == 0 || n_traj == 0 {
        return Err(Error::Empty {
            field: "q_c_first / cost_returns",
        });
    }
    check_len("q_c_first (m * n_traj)", m * n_traj, q_c_first.len())?;
    check_finite("q_c_first", q_c_first)?;
    check_finite("cost_returns", cost_returns)?;
    Ok((0..n_traj)
        .into_par_iter()
        .map(|j| {
            let mut best = 0usize;
            let mut best_d = f32::INFINITY;
            for k in 0..m {
                let d = (q_c_first[k * n_traj + j] - cost_returns[j]).abs();
                if d < best_d {
                    best_d = d;
                    best = k;
                }
            }
            best as i64
        })
        .collect())
}
