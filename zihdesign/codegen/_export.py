"""The exported C library as a file set: generation in memory, atomic publication on disk."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zihdesign._core.io import lock, stage
from zihdesign._version import __version__
from zihdesign.codegen._c_files import makefile, readme, sim_source, test_source
from zihdesign.codegen._c_source import agent_header, agent_source
from zihdesign.codegen._c_udp import udp_agent_source
from zihdesign.codegen._model import AgentModel
from zihdesign.errors import SpecError
from zihdesign.parameters import ProtocolParameters

__all__ = ["EXPORT_JSON", "CExport", "c_library", "write_c_library"]

#: The index of an exported set: what was exported, and the sha256 of every file.
EXPORT_JSON = "export.json"

#: Keys of ``info`` written into the header's comment block.
_INFO_KEYS = ("design", "zihdesign version", "certificate", "status", "spec sha256")


def c_library(
    params: ProtocolParameters,
    laplacian: Any,
    *,
    canonical: Any = None,
    eso: Mapping[str, Any] | None = None,
    info: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """The C99 library of one agent, as ``{file name: text}``.

    Parameters
    ----------
    params : ProtocolParameters
        The design's parameters.
    laplacian : array_like, scipy.sparse matrix or Graph-like
        The network's Laplacian ``L = D - A``.
    canonical : object, optional
        A linear plant's canonical form (attributes ``a``, ``P``, ``P_inv``, with
        ``x_c = P x``): the library carries each agent's plant model and ``zih_sim.c``.
    eso : mapping, optional
        A strict-feedback design's sampled controller instead (ESO settings).
    info : mapping, optional
        Text for the header's comment block: ``design``, ``zihdesign version``,
        ``certificate``, ``status``, ``spec sha256``.

    Returns
    -------
    dict
        ``zih_agent.h``, ``zih_agent.c``, ``zih_test.c``, ``Makefile``, ``README.md`` and,
        for linear designs, ``zih_sim.c`` and ``zih_agent_udp.c`` (one agent as a process
        on a UDP socket, ``zihdesign loopback``).

    Raises
    ------
    SpecError
        An input is malformed or outside what the C library serves (see
        :meth:`zihdesign.codegen.AgentModel.build`).
    """
    model = AgentModel.build(params, laplacian, canonical=canonical,
                             eso=None if eso is None else dict(eso))
    meta = {"zihdesign version": __version__, **{k: str(v) for k, v in (info or {}).items()}}
    unknown = sorted(set(meta) - set(_INFO_KEYS))
    if unknown:
        raise SpecError(f"unknown keys {unknown}; valid: {list(_INFO_KEYS)}", field="export.info")
    files = {
        "zih_agent.h": agent_header(model, meta),
        "zih_agent.c": agent_source(model, meta),
        "zih_test.c": test_source(model),
        "Makefile": makefile(model),
        "README.md": readme(model, meta),
    }
    if model.kind == "linear":
        files["zih_sim.c"] = sim_source(model)
        files["zih_agent_udp.c"] = udp_agent_source(model)
    return files


@dataclass(frozen=True)
class CExport:
    """What :func:`write_c_library` (and ``zihdesign export``) wrote.

    Attributes
    ----------
    directory : str
        The output folder.
    files : tuple of str
        The file names written (``export.json`` lists their sha256).
    kind : str
        ``"linear"`` or ``"strict-feedback"``.
    n_agents, order, K, bits, datagram_bytes, beta_table_length : int
        The library's ``ZIH_N``, ``ZIH_R``, ``ZIH_K``, ``ZIH_BITS``,
        ``ZIH_DATAGRAM_BYTES`` and ``ZIH_BETA_TABLE_LEN``.
    info : dict
        The header's comment block (design name, version, certificate, status, spec hash).
    """

    directory: str
    files: tuple[str, ...]
    kind: str
    n_agents: int
    order: int
    K: int
    bits: int
    datagram_bytes: int
    beta_table_length: int
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the content of ``export.json`` without ``outputs``)."""
        return {
            "export": "c99",
            "directory": self.directory,
            "files": list(self.files),
            "kind": self.kind,
            "n_agents": self.n_agents,
            "order": self.order,
            "K": self.K,
            "bits": self.bits,
            "datagram_bytes": self.datagram_bytes,
            "beta_table_length": self.beta_table_length,
            "info": dict(self.info),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CExport:
        """Inverse of :meth:`to_dict` (``export.json`` content; ``outputs`` ignored)."""
        try:
            return cls(
                directory=str(d["directory"]),
                files=tuple(str(f) for f in d["files"]),
                kind=str(d["kind"]),
                n_agents=int(d["n_agents"]),
                order=int(d["order"]),
                K=int(d["K"]),
                bits=int(d["bits"]),
                datagram_bytes=int(d["datagram_bytes"]),
                beta_table_length=int(d["beta_table_length"]),
                info=dict(d.get("info") or {}),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise SpecError(f"malformed export record ({exc})", field=EXPORT_JSON) from None

    def __repr__(self) -> str:
        return (
            f"CExport({self.directory!r}, {self.kind}, N={self.n_agents}, r={self.order}, "
            f"K={self.K}, bits={self.bits}, files={len(self.files)})"
        )


def write_c_library(
    directory: str | Path,
    params: ProtocolParameters,
    laplacian: Any,
    *,
    canonical: Any = None,
    eso: Mapping[str, Any] | None = None,
    info: Mapping[str, str] | None = None,
) -> CExport:
    """Write the library of :func:`c_library` into ``directory``, all files or none.

    The files are staged and published together with ``export.json`` (their sha256)
    under the folder's lock (:mod:`zihdesign._core.io`): a reader never sees half a set.

    Returns
    -------
    CExport
        What was written.

    Raises
    ------
    SpecError
        As :func:`c_library`.
    OutputError
        The folder cannot be written or another zihdesign run holds it.
    """
    files = c_library(params, laplacian, canonical=canonical, eso=eso, info=info)
    model = AgentModel.build(params, laplacian, canonical=canonical,
                             eso=None if eso is None else dict(eso))
    meta = {"zihdesign version": __version__, **{k: str(v) for k, v in (info or {}).items()}}
    record = CExport(
        directory=str(directory),
        files=tuple(files),
        kind=model.kind,
        n_agents=model.n,
        order=model.r,
        K=model.K,
        bits=model.bits,
        datagram_bytes=model.datagram_bytes,
        beta_table_length=len(model.beta),
        info=meta,
    )
    with lock(directory), stage(directory, EXPORT_JSON) as st:
        for name, text in files.items():
            st.write(name, text)
        st.publish(record.to_dict())
    return record
