"""The extended state observer (Section III): operating set, bounds M and eps, Remark 3."""

from zihdesign.eso._eso import EsoBounds, OperatingSet, eso_bounds, operating_set, sup_abs_F
from zihdesign.eso._settings import EsoSettings

__all__ = ["EsoBounds", "EsoSettings", "OperatingSet", "eso_bounds", "operating_set", "sup_abs_F"]
