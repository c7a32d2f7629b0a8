r"""vptorch: policy search over closed-form DMPs, directed by taught via-points.

Notation (Schroecker, Ben Amor, Thomaz, AAMAS 2016; equation numbers are the paper's):

- D DoFs, K basis functions, θ = (θ_1, …, θ_D), θ_j = (g_j, w_j1 … w_jK), P = D (K + 1).
- y(t) = M_t θ + c_t: the DMP's closed form (Eqs. 7–15, Appendix A), M_t of shape (D, P).
- π(θ | Φ) = N(θ; A Φ, Σ): a policy with context features Φ ∈ R^F, last entry 1.
- A via-point (t*, y*, σ_y) with y* = B Φ conditions π exactly (Eqs. 18–21, 26–28).
- (Contextual) REPS updates π from rewards (:mod:`vptorch.objectives`), Algorithm 1 in
  :mod:`vptorch.search`.

Tensors are float64 unless the caller passes another dtype and follow their inputs' device.
"""

from .checkpoint import CheckpointError, CheckpointMismatchError
from .distributions import LinearGaussian
from .dmp import DMP
from .methods import CMAES, CREPS, PIBB, REPS, MixtureREPS, SearchMethod
from .mixture import MixturePolicy
from .modules import LinearGaussianModule
from .policy import DMPPolicy
from .search import PolicySearch
from .teachers import ScheduledTeacher, SimulatedTeacher, Teacher
from .viapoints import ViaPoint, condition_gaussian, observation_model

__all__ = [
    "CMAES",
    "CREPS",
    "PIBB",
    "REPS",
    "MixtureREPS",
    "SearchMethod",
    "CheckpointError",
    "CheckpointMismatchError",
    "DMP",
    "DMPPolicy",
    "LinearGaussian",
    "LinearGaussianModule",
    "MixturePolicy",
    "PolicySearch",
    "ScheduledTeacher",
    "SimulatedTeacher",
    "Teacher",
    "ViaPoint",
    "condition_gaussian",
    "observation_model",
]
__version__ = "0.2.0"
