"""Table 1's baselines, one module each, trained by `cqdt.algos.trainer`."""

from __future__ import annotations

from cqdt.algos.base import Baseline
from cqdt.algos.bc import BCAll, BCSafe
from cqdt.algos.bcq_lag import BCQLag
from cqdt.algos.bear_lag import BEARLag
from cqdt.algos.coptidice import COptiDICE
from cqdt.algos.cql import CQL

#: the MLP baselines by `--algo` name (`cpq` reuses `cqdt.critics`: see `algos/cpq.py`).
MLP_BASELINES: dict[str, type[Baseline]] = {
    cls.name: cls for cls in (BCAll, BCSafe, BCQLag, BEARLag, COptiDICE, CQL)
}

__all__ = ["MLP_BASELINES", "BCAll", "BCQLag", "BCSafe", "BEARLag", "Baseline", "COptiDICE"]
