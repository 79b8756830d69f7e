"""CPQ critics for a list of cost limits, trained in one vectorised run (CQDT step 1).

cfg = CPQConfig.preset("paper")            # or "cpu-small"
run_dir = train_cpq(dataset, [10, 20, 40], cfg, "runs/cpq", episode_len=300)
bank = CriticBank.load(run_dir)
q_r, q_c = bank.evaluate(dataset, units="horizon")   # float32 [m, N], RTG/CTG units
"""

from cqdt.critics.bank import CriticBank
from cqdt.critics.config import CPQConfig, discounted_threshold, validate_kappas
from cqdt.critics.train import train_cpq

__all__ = ["CPQConfig", "CriticBank", "discounted_threshold", "train_cpq", "validate_kappas"]
