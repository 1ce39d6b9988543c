"""Code generation: each agent's protocol as a dependency-free C99 library.

:func:`c_library` turns plain objects (the :class:`~zihdesign.ProtocolParameters`, the
Laplacian, a linear plant's canonical form or a strict-feedback design's ESO settings)
into the files of one agent's library; :func:`write_c_library` publishes them
atomically. No Spec is seen here: :meth:`zihdesign.Design.export_c` and
``zihdesign export`` gather the objects. See ``docs/deploy.md`` and
``docs/wire-format.md``.
"""

from zihdesign.codegen._eso import ESO_STEPS_PER_EPS, eso_inputs
from zihdesign.codegen._export import EXPORT_JSON, CExport, c_library, write_c_library
from zihdesign.codegen._model import BETA_TABLE_MAX, BITS_MAX, AgentModel

__all__ = [
    "BETA_TABLE_MAX",
    "BITS_MAX",
    "ESO_STEPS_PER_EPS",
    "EXPORT_JSON",
    "AgentModel",
    "CExport",
    "c_library",
    "eso_inputs",
    "write_c_library",
]
