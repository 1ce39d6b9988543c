"""The extended state observer (Section III): operating set, bounds M, sup ``|F|``, Remark 3.

The ESO gains l and the matrix E of (34) live in :mod:`zihdesign.gains`
(:func:`~zihdesign.gains.choose_eso_gains`, :func:`~zihdesign.gains.validate_eso_gains`,
:func:`~zihdesign.gains.eso_matrix`, re-exported here). This layer sees no spec: every
function takes the plant, the initial set, k, T and the horizon explicitly.
"""

from zihdesign.eso._eso import (
    DEFAULT_M_MARGIN,
    M_RAISE_TOL,
    EsoBounds,
    OperatingSet,
    eso_bounds,
    operating_set,
    raise_M,
    run_envelope,
    sup_abs_F,
)
from zihdesign.eso._settings import EsoSettings
from zihdesign.gains import choose_eso_gains, eso_matrix, validate_eso_gains

__all__ = [
    "DEFAULT_M_MARGIN",
    "M_RAISE_TOL",
    "EsoBounds",
    "EsoSettings",
    "OperatingSet",
    "choose_eso_gains",
    "eso_bounds",
    "eso_matrix",
    "operating_set",
    "raise_M",
    "run_envelope",
    "sup_abs_F",
    "validate_eso_gains",
]
