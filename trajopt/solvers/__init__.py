"""What runs a built programme and returns a raw solution: the Bellman recursion, the CasADi
``nlpsol`` backends (one file each, with its own status map), and CVXPY's MIP backends.

:data:`NLP_SOLVERS` is the registry of NLP backends; adding one is a file and an entry. The
MIP backends are :data:`trajopt.solvers.cvxpy_backend.MIP_SOLVERS` (it loads CVXPY).
"""

from trajopt.errors import lookup
from trajopt.solvers.fatrop import FATROP
from trajopt.solvers.ipopt import IPOPT
from trajopt.solvers.nlpsol import NLPSolver
from trajopt.solvers.sqpmethod import SQPMETHOD

__all__ = ["NLP_SOLVERS", "get_nlp_solver"]

#: Registry of CasADi NLP backends, keyed by the name given to ``solver=``.
NLP_SOLVERS: dict[str, NLPSolver] = {s.name: s for s in (IPOPT, SQPMETHOD, FATROP)}


def get_nlp_solver(name: str) -> NLPSolver:
    """Look an NLP backend up; an unknown name lists the valid ones."""
    return lookup(NLP_SOLVERS, name, "NLP solver")
