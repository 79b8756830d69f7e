"""Faithfulness and speed of the Table 1 baselines against OSRL's own code, in one process.

For each of BC, BCQ-L, BEAR-L and COptiDICE this builds OSRL's model and ours (one κ),
copies OSRL's initial weights into ours, feeds both the same minibatch (drawn by our
`TransitionTable` from a synthetic DSRL-shaped dataset) and the same random stream (OSRL
draws from torch's global generator seeded s, ours from a generator seeded s), runs one
few updates each (`--steps`, default 3), and compares every loss and every updated
parameter (targets included):

    max_abs_diff[algo]     the largest |ours − OSRL| over all updated tensors (target 1e-5)

With `--speed` it also times updates (min over repeats, alternating sides) at a given
batch size: OSRL's update for one κ, ours for one κ and ours for 3 κ at once:

    ours_vs_osrl[algo]     time(OSRL, 1 κ) / time(ours, 1 κ)   (> 1: ours faster)
    ours_m3_per_kappa[algo] time(OSRL, 1 κ) / (time(ours, 3 κ) / 3)

OSRL is imported from a checkout (`--osrl` or $OSRL_SRC): only `osrl/common/net.py` and
`osrl/algorithms/{bc,bcql,bearl,coptidice}.py` are loaded, by path; `fsrl.utils` (its
logger) is stubbed when absent. Nothing from OSRL is copied into cqdt.

Usage: OSRL_SRC=/path/to/OSRL python benchmarks/osrl_baselines.py [--speed] [--batch 2048]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cqdt.algos import MLP_BASELINES, Baseline
from cqdt.algos.base import Transitions, TransitionTable
from cqdt.critics.nets import BatchedLinear
from cqdt.presets import preset
from cqdt.runtime import keep_freed_memory

OBS_DIM, ACT_DIM, T, KAPPA = 8, 2, 300, 10.0
HIDDEN = [256, 256]


BASELINE_MODULES = (
    "common.net",
    "algorithms.bc",
    "algorithms.bcql",
    "algorithms.bearl",
    "algorithms.coptidice",
)


def load_osrl(root: Path, names: tuple[str, ...] = BASELINE_MODULES) -> dict[str, types.ModuleType]:
    """OSRL modules (`names` under `osrl.`), loaded by file path under their package names
    so that OSRL's package `__init__` files (and what they import) are skipped."""
    if "fsrl.utils" not in sys.modules:
        try:
            import fsrl.utils  # noqa: F401
        except ImportError:
            utils = types.ModuleType("fsrl.utils")

            class DummyLogger:
                def store(self, **kwargs: Any) -> None:
                    pass

            utils.DummyLogger = DummyLogger  # type: ignore[attr-defined]
            utils.WandbLogger = DummyLogger  # type: ignore[attr-defined]
            sys.modules["fsrl"] = types.ModuleType("fsrl")
            sys.modules["fsrl.utils"] = utils
    for pkg in ("osrl", "osrl.common", "osrl.algorithms"):
        if pkg not in sys.modules:
            mod = types.ModuleType(pkg)
            mod.__path__ = [str(root / pkg.replace(".", "/"))]
            sys.modules[pkg] = mod
    out = {}
    for name in names:
        full = f"osrl.{name}"
        if full in sys.modules:
            out[name.split(".")[-1]] = sys.modules[full]
            continue
        spec = importlib.util.spec_from_file_location(
            full, root / f"osrl/{name.replace('.', '/')}.py"
        )
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        spec.loader.exec_module(module)
        out[name.split(".")[-1]] = module
    return out


def synthetic_dataset(n_traj: int = 40, length: int = 50, seed: int = 0) -> dict[str, np.ndarray]:
    """DSRL-shaped random data: terminals and timeouts both present, binary costs."""
    rng = np.random.default_rng(seed)
    n = n_traj * length
    obs = rng.normal(size=(n, OBS_DIM)).astype(np.float32)
    timeouts = np.zeros(n, bool)
    terminals = np.zeros(n, bool)
    ends = np.arange(length - 1, n, length)
    timeouts[ends[::2]] = True
    terminals[ends[1::2]] = True
    return {
        "observations": obs,
        "next_observations": rng.normal(size=(n, OBS_DIM)).astype(np.float32),
        "actions": rng.uniform(-0.95, 0.95, size=(n, ACT_DIM)).astype(np.float32),
        "rewards": rng.uniform(0, 2, size=n).astype(np.float32),
        "costs": (rng.uniform(size=n) < 0.3).astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def _put(lin: BatchedLinear, g: int, weight: torch.Tensor, bias: torch.Tensor) -> None:
    with torch.no_grad():
        lin.weight[g].copy_(weight.T)
        lin.bias[g, 0].copy_(bias)


def _linears(seq: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in seq.modules() if isinstance(m, torch.nn.Linear)]


def _put_mlp(ours: Any, g: int, theirs: list[torch.nn.Linear]) -> None:
    for lin, src in zip(ours.layers, theirs, strict=True):
        _put(lin, g, src.weight, src.bias)


def _put_gaussian(ours: Any, theirs: Any) -> None:
    """OSRL's trunk + (μ, log σ) heads -> our one MLP whose last layer emits both."""
    trunk = _linears(theirs.net)
    _put_mlp_prefix(ours.net, trunk)
    last = ours.net.layers[-1]
    w = torch.cat([theirs.mu_layer.weight, theirs.log_std_layer.weight], 0)
    b = torch.cat([theirs.mu_layer.bias, theirs.log_std_layer.bias], 0)
    _put(last, 0, w, b)


def _put_mlp_prefix(ours: Any, theirs: list[torch.nn.Linear]) -> None:
    for lin, src in zip(ours.layers[: len(theirs)], theirs, strict=True):
        _put(lin, 0, src.weight, src.bias)


def _put_double_critic(ours: Any, theirs: Any) -> None:
    members = list(theirs.q1_nets) + list(theirs.q2_nets)
    for g, net in enumerate(members):
        _put_mlp(ours.net, g, _linears(net))


def _put_vae(ours: Any, theirs: Any) -> None:
    enc = _linears(ours.encoder)
    dec = _linears(ours.decoder)
    with torch.no_grad():
        for dst, src in (
            (enc[0], theirs.e1),
            (enc[1], theirs.e2),
            (dec[0], theirs.d1),
            (dec[1], theirs.d2),
            (dec[2], theirs.d3),
        ):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        enc[2].weight.copy_(torch.cat([theirs.mean.weight, theirs.log_std.weight], 0))
        enc[2].bias.copy_(torch.cat([theirs.mean.bias, theirs.log_std.bias], 0))


def _sync_targets(ours: Baseline) -> None:
    for name in ("actor", "critic_r", "critic_c"):
        if hasattr(ours, f"{name}_targ"):
            getattr(ours, f"{name}_targ").load_state_dict(getattr(ours, name).state_dict())


def _params_ours(ours: Baseline, algo: str) -> dict[str, torch.Tensor]:
    """Our updated tensors in OSRL's layout, keyed by OSRL's names."""
    out: dict[str, torch.Tensor] = {}

    def mlp(prefix: str, net: Any, g: int, names: list[str]) -> None:
        for lin, name in zip(net.layers, names, strict=True):
            out[f"{prefix}.{name}.weight"] = lin.weight[g].T.detach()
            out[f"{prefix}.{name}.bias"] = lin.bias[g, 0].detach()

    def gaussian(prefix: str, actor: Any) -> None:
        h = len(actor.net.layers) - 1
        mlp(prefix, _Prefix(actor.net, h), 0, [f"net.{2 * i}" for i in range(h)])
        last = actor.net.layers[-1]
        w, b = last.weight[0].T.detach(), last.bias[0, 0].detach()
        out[f"{prefix}.mu_layer.weight"], out[f"{prefix}.log_std_layer.weight"] = w.split(ACT_DIM)
        out[f"{prefix}.mu_layer.bias"], out[f"{prefix}.log_std_layer.bias"] = b.split(ACT_DIM)

    def double(prefix: str, critic: Any) -> None:
        n = critic.n // 2
        for g in range(critic.n):
            head, j = ("q1_nets", g) if g < n else ("q2_nets", g - n)
            mlp(f"{prefix}.{head}.{j}", critic.net, g, ["0", "2", "4"])

    def vae(prefix: str, v: Any) -> None:
        enc, dec = _linears(v.encoder), _linears(v.decoder)
        for lin, name in zip(enc[:2] + dec, ["e1", "e2", "d1", "d2", "d3"], strict=True):
            out[f"{prefix}.{name}.weight"] = lin.weight.detach()
            out[f"{prefix}.{name}.bias"] = lin.bias.detach()
        w, b = enc[2].weight.detach(), enc[2].bias.detach()
        half = w.shape[0] // 2
        out[f"{prefix}.mean.weight"], out[f"{prefix}.log_std.weight"] = w[:half], w[half:]
        out[f"{prefix}.mean.bias"], out[f"{prefix}.log_std.bias"] = b[:half], b[half:]

    if algo in ("bc-all", "bc-safe"):
        mlp("actor.pi", ours.actor, 0, ["0", "2", "4"])
    elif algo == "bcq-lag":
        mlp("actor.pi", ours.actor.net, 0, ["0", "2", "4"])
        mlp("actor_old.pi", ours.actor_targ.net, 0, ["0", "2", "4"])
    elif algo in ("bear-lag", "coptidice"):
        gaussian("actor", ours.actor)
        if algo == "bear-lag":
            gaussian("actor_old", ours.actor_targ)
    if algo in ("bcq-lag", "bear-lag"):
        double("critic", ours.critic_r)
        double("cost_critic", ours.critic_c)
        double("critic_old", ours.critic_r_targ)
        double("cost_critic_old", ours.critic_c_targ)
        vae("vae", ours.vae)
    if algo == "coptidice":
        for prefix, net in (("nu_network", ours.nu), ("chi_network", ours.chi)):
            for g in range(net.n):
                mlp(f"{prefix}.q_nets.{g}", net.net, g, ["0", "2", "4"])
    return out


class _Prefix:
    """The first `h` layers of a BatchedMLP, for `mlp` above."""

    def __init__(self, net: Any, h: int) -> None:
        self.layers = list(net.layers)[:h]


def build_pair(
    algo: str, osrl: dict[str, Any], table: TransitionTable, m: int = 1
) -> tuple[Any, Baseline]:
    """(OSRL model + its step function, our model) with identical initial weights."""
    cfg = preset("paper")
    kappas = [KAPPA * (i + 1) for i in range(m)]
    ours = MLP_BASELINES[algo](kappas, OBS_DIM, ACT_DIM, T, cfg, table)
    common = {"state_dim": OBS_DIM, "action_dim": ACT_DIM, "max_action": 1.0}
    if algo in ("bc-all", "bc-safe"):
        theirs = osrl["bc"].BC(a_hidden_sizes=HIDDEN, episode_len=T, **common)
        theirs.setup_optimizers(1e-3)
        for g in range(ours.m):
            _put_mlp(ours.actor, g, _linears(theirs.actor.pi))
    elif algo in ("bcq-lag", "bear-lag"):
        kw = dict(
            a_hidden_sizes=HIDDEN,
            c_hidden_sizes=HIDDEN,
            vae_hidden_sizes=400,
            sample_action_num=10,
            gamma=0.99,
            tau=0.005,
            lmbda=0.75,
            beta=0.5,
            PID=[0.1, 0.003, 0.001],
            num_q=2,
            num_qc=2,
            cost_limit=KAPPA,
            episode_len=T,
        )
        if algo == "bcq-lag":
            theirs = osrl["bcql"].BCQL(phi=0.05, **kw, **common)
            theirs.setup_optimizers(1e-3, 1e-3, 1e-3)
            for g in range(ours.m):
                _put_mlp(ours.actor.net, g, _linears(theirs.actor.pi))
        else:
            theirs = osrl["bearl"].BEARL(
                mmd_sigma=50,
                target_mmd_thresh=0.05,
                num_samples_mmd_match=10,
                kernel="gaussian",
                start_update_policy_step=0,
                **kw,
                **common,
            )
            theirs.setup_optimizers(1e-3, 1e-3, 1e-3, 1e-3)
            _put_gaussian(ours.actor, theirs.actor)
        _put_double_critic(ours.critic_r, theirs.critic)
        _put_double_critic(ours.critic_c, theirs.cost_critic)
        _put_vae(ours.vae, theirs.vae)
    else:
        theirs = osrl["coptidice"].COptiDICE(
            f_type="softchi",
            init_state_propotion=table.init_share,
            observations_std=table.obs_std.numpy(),
            actions_std=table.act_std.numpy(),
            a_hidden_sizes=HIDDEN,
            c_hidden_sizes=HIDDEN,
            gamma=0.99,
            alpha=0.5,
            cost_ub_epsilon=0.01,
            num_nu=2,
            num_chi=2,
            cost_limit=KAPPA,
            episode_len=T,
            **common,
        )
        theirs.setup_optimizers(1e-4, 1e-4, 1e-4)
        _put_gaussian(ours.actor, theirs.actor)
        for mine, net in ((ours.nu, theirs.nu_network), (ours.chi, theirs.chi_network)):
            for g, q in enumerate(net.q_nets):
                _put_mlp(mine.net, g, _linears(q))
    _sync_targets(ours)
    return theirs, ours


def osrl_step(algo: str, theirs: Any, b: Transitions) -> dict[str, float]:
    """One OSRL update in its trainer's order; the stats its functions return."""
    stats: dict[str, float] = {}
    if algo in ("bc-all", "bc-safe"):
        stats.update(theirs.actor_loss(b.obs, b.act)[1])
    elif algo in ("bcq-lag", "bear-lag"):
        stats.update(theirs.vae_loss(b.obs, b.act)[1])
        stats.update(theirs.critic_loss(b.obs, b.next_obs, b.act, b.reward, b.done)[1])
        stats.update(theirs.cost_critic_loss(b.obs, b.next_obs, b.act, b.cost, b.done)[1])
        stats.update(theirs.actor_loss(b.obs)[1])
        theirs.sync_weight()
    else:
        stats.update(theirs.update((b.obs, b.next_obs, b.act, b.reward, b.cost, b.done, b.is_init)))
    return stats


#: our metric name -> OSRL's stat name, per algorithm (the losses compared).
LOSSES = {
    "bc-all": {"loss/actor": "loss/actor_loss"},
    "bcq-lag": {
        "loss/vae": "loss/loss_vae",
        "loss/critic_r": "loss/critic_loss",
        "loss/critic_c": "loss/cost_critic_loss",
        "loss/actor": "loss/actor_loss",
        "lagrangian": "loss/lagrangian",
    },
    "coptidice": {
        "loss/nu": "loss/nu_loss",
        "loss/chi": "loss/chi_loss",
        "loss/actor": "loss/actor_loss",
        "kl": "loss/D_kl",
        "lagrangian": "loss/lmbda",
        "tau": "loss/tau",
    },
}
LOSSES["bear-lag"] = {**LOSSES["bcq-lag"], "mmd": "loss/mmd_loss", "alpha": "loss/alpha_value"}


def compare(
    algo: str, osrl: dict[str, Any], table: TransitionTable, batch: int, seed: int, steps: int
) -> dict[str, float]:
    """Largest |ours − OSRL| over the updated tensors and over the losses, and the size of
    the update itself (so the first is read against the second)."""
    theirs, ours = build_pair(algo, osrl, table)
    before = {k: v.detach().clone() for k, v in theirs.named_parameters()}
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    loss_diff = 0.0
    for _ in range(steps):  # Adam's first step is ~lr·sign(g): later steps test |g| too
        b = table.gather(torch.from_numpy(rng.integers(0, len(table), batch)))
        stats = osrl_step(algo, theirs, b)  # draws from torch's global generator
        metrics = ours.update(b, gen)  # the same stream from our own generator
        loss_diff = max(
            loss_diff,
            *(abs(float(metrics[k][0]) - float(stats[ref])) for k, ref in LOSSES[algo].items()),
        )
    update = max(float((v.detach() - before[k]).abs().max()) for k, v in theirs.named_parameters())
    mine = _params_ours(ours, algo)
    theirs_params = dict(theirs.named_parameters())
    theirs_params.update({k: v for k, v in theirs.state_dict().items() if k not in theirs_params})
    worst = 0.0
    for name, value in mine.items():
        ref = theirs_params[name].detach().reshape(value.shape)
        worst = max(worst, float((value - ref).abs().max()))
    pairs: list[tuple[torch.Tensor, torch.Tensor]] = []
    if algo == "bear-lag":
        pairs = [(ours.log_alpha[0], theirs.log_alpha)]
    elif algo == "coptidice":
        pairs = [(ours.lmbda[0], theirs.lmbda[0]), (ours.tau[0], theirs.tau[0])]
    for a, r in pairs:
        worst = max(worst, float((a.detach() - r.detach()).abs().max()))
    return {"params": worst, "losses": loss_diff, "update_size": update}


def seconds_per_update(step: Any, repeats: int) -> float:
    step()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        step()
        best = min(best, time.perf_counter() - t)
    return best


def time_updates(
    algo: str, osrl: dict[str, Any], table: TransitionTable, b: Transitions, repeats: int
) -> dict[str, float]:
    """Seconds per update: OSRL (1 κ), ours (1 κ), ours (3 κ at once)."""
    theirs, ours = build_pair(algo, osrl, table)
    gen = torch.Generator().manual_seed(0)
    out = {
        "osrl": seconds_per_update(lambda: osrl_step(algo, theirs, b), repeats),
        "ours": seconds_per_update(lambda: ours.update(b, gen), repeats),
    }
    if MLP_BASELINES[algo].per_kappa:  # BC-All has one policy whatever the κ list
        _, ours3 = build_pair(algo, osrl, table, m=3)
        out["ours_m3"] = seconds_per_update(lambda: ours3.update(b, gen), repeats)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--osrl", default=os.environ.get("OSRL_SRC", ""), help="OSRL checkout")
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=3, help="updates compared in a row")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--speed", action="store_true", help="also time the updates")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--no-keep-freed-memory",
        dest="keep_freed_memory",
        action="store_false",
        help="leave glibc's allocator defaults (cqdt's trainers change them for both sides)",
    )
    args = ap.parse_args()
    if not args.osrl:
        sys.exit("set --osrl or $OSRL_SRC to an OSRL checkout")
    torch.set_num_threads(args.threads)
    if args.keep_freed_memory:  # what cqdt's trainers do; process-wide, so OSRL gains too
        keep_freed_memory()
    osrl = load_osrl(Path(args.osrl))
    table = TransitionTable(
        synthetic_dataset(), reward_scale=0.1, cost_scale=1.0, device=torch.device("cpu")
    )
    algos = ("bc-all", "bcq-lag", "bear-lag", "coptidice")
    report: dict[str, Any] = {
        "machine": platform.processor() or platform.machine(),
        "threads": args.threads,
        "batch": args.batch,
        "torch": torch.__version__,
        "steps": args.steps,
        "keep_freed_memory": args.keep_freed_memory,
        "max_abs_diff": {},
    }
    for algo in algos:
        report["max_abs_diff"][algo] = compare(algo, osrl, table, args.batch, args.seed, args.steps)
    if args.speed:
        report["ours_vs_osrl"], report["ours_m3_per_kappa"] = {}, {}
        idx = torch.from_numpy(np.random.default_rng(1).integers(0, len(table), args.batch))
        b = table.gather(idx)
        for algo in algos:
            times = time_updates(algo, osrl, table, b, args.repeats)
            report["ours_vs_osrl"][algo] = times["osrl"] / times["ours"]
            if "ours_m3" in times:
                report["ours_m3_per_kappa"][algo] = times["osrl"] / (times["ours_m3"] / 3)
            report.setdefault("seconds", {})[algo] = times
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
