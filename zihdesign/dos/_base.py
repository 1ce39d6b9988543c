"""The base class of the DoS models, their registry and the one spec -> model function.

Every :class:`DosModel` subclass registers itself under its ``name`` when its class
statement runs, so :func:`make_dos_model` (which :meth:`DosModel.from_dict` calls) imports
none of the modules that define the models; importing :mod:`zihdesign.dos` has registered
them all.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import fields
from typing import Any, ClassVar

import numpy as np

from zihdesign._core.io import to_jsonable
from zihdesign.dos._pattern import DosPattern
from zihdesign.dos._validate import as_rng, check_count, check_T, integer
from zihdesign.errors import DosError

__all__ = ["MODELS", "DosModel", "make_dos_model", "model_keys", "register"]

#: Valid values of the ``model`` key of a ``[dos]`` table, in the order errors list them.
MODELS: tuple[str, ...] = (
    "none",
    "instants",
    "sustained",
    "bounded",
    "persis-tesi",
    "bernoulli",
    "gilbert-elliott",
    "periodic",
)

_CLASSES: dict[str, type[DosModel]] = {}


def _compiled(backend: str) -> bool:
    """Whether a one-run sampler runs compiled: numba's presence decides "auto"."""
    if backend == "numpy":
        return False
    try:
        import numba  # noqa: F401  deferred: heavy, and only the compiled sampler needs it
    except ImportError as exc:
        if backend == "numba":
            raise DosError(f"numba cannot be imported ({exc}); use backend='numpy'",
                           field="backend") from None
        return False
    return True


def register(cls: type[DosModel]) -> None:
    """Enter a model class that declares one of the :data:`MODELS` names.

    A class that inherits its ``name`` (a subclass of a model) or declares a name outside
    the spec vocabulary (a user's own model) is left out: ``make_dos_model`` cannot build
    it, but it samples like any other model. Declaring a name another class holds is an
    error, so a spec name always means one class.
    """
    name = cls.__dict__.get("name")
    if name not in MODELS:
        return
    held = _CLASSES.get(name)
    if held is not None and (held.__module__, held.__qualname__) != (
        cls.__module__,
        cls.__qualname__,
    ):
        raise TypeError(f"DoS model {name!r} is already {held.__qualname__}")
    _CLASSES[name] = cls


def model_keys(name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(all keys, required keys) of the registered model ``name``."""
    fs = [f for f in dataclasses.fields(_CLASSES[name]) if not f.name.startswith("_")]  # type: ignore[arg-type]
    required = tuple(
        f.name for f in fs
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )
    return tuple(f.name for f in fs), required


def _canonical(name: str) -> str:
    return name.strip().lower().replace("_", "-")


def make_dos_model(table: Mapping[str, Any], *, where: str = "dos") -> DosModel:
    """Build a DoS model from a spec table such as a TOML ``[dos]`` section.

    Parameters
    ----------
    table : mapping
        ``model`` (one of :data:`MODELS`; case and ``_``/``-`` are not significant) and
        that model's keys (:data:`MODEL_KEYS`). A ``seed`` key is accepted (it must be
        an int >= 0) and ignored: the caller turns it into the ``rng`` of ``sample``.
    where : str
        Dotted path of the table, used as the prefix of error fields.

    Returns
    -------
    DosModel

    Raises
    ------
    DosError
        Unknown model or key, missing required key, wrong type or out-of-range value;
        the field is ``<where>.<key>``.
    """
    if not isinstance(table, Mapping):
        raise DosError(f"a [dos] table must be a table (dict), got {type(table).__name__}",
                       field=where)
    for key in table:
        if not isinstance(key, str):
            raise DosError(f"keys must be strings, got {key!r}", field=where)
    if "model" not in table:
        raise DosError(f"missing key 'model'; valid models: {', '.join(MODELS)}",
                       field=f"{where}.model")
    raw = table["model"]
    if not isinstance(raw, str):
        raise DosError(f"must be a string, one of {', '.join(MODELS)}; got {raw!r}",
                       field=f"{where}.model")
    name = _canonical(raw)
    if name not in _CLASSES:
        raise DosError(f"unknown DoS model {raw!r}; valid models: {', '.join(MODELS)}",
                       field=f"{where}.model")
    if "seed" in table:
        integer(table["seed"], f"{where}.seed", lo=0)
    keys, required = model_keys(name)
    params = {k: v for k, v in table.items() if k not in ("model", "seed")}
    for key in params:
        if key not in keys:
            valid = ", ".join(("model", "seed", *keys))
            raise DosError(
                f"unknown key {key!r} for DoS model {name!r}; valid keys: {valid}",
                field=f"{where}.{key}",
            )
    for key in required:
        if key not in params:
            raise DosError(f"DoS model {name!r} requires key {key!r}", field=f"{where}.{key}")
    return _CLASSES[name](**params, _where=where)


class DosModel:
    """Base class of the DoS models.

    Subclasses are frozen dataclasses with a class attribute ``name`` (the spec name,
    e.g. ``"sustained"``) and implement ``_batch``.
    """

    name: ClassVar[str] = ""
    #: Whether sampling draws random numbers (and therefore needs ``rng``).
    random: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # Each concrete model enters the registry that make_dos_model reads, so the spec ->
        # model function needs no import of the modules that define the models.
        register(cls)

    # ----------------------------------------------------------------- sampling
    def sample_batch(
        self, runs: int, n_attempts: int, *, T: float, rng: np.random.Generator | int | None = None
    ) -> np.ndarray:
        """Draw ``runs`` independent patterns at once.

        Parameters
        ----------
        runs : int
            Number of Monte-Carlo runs (>= 1).
        n_attempts : int
            Attempts k = 0 .. n_attempts - 1 per run (>= 1).
        T : float
            Sampling period in seconds.
        rng : numpy.random.Generator or int, optional
            Source of randomness (an int is a seed for :func:`numpy.random.default_rng`).
            Required by the random models; ignored by the deterministic ones.

        Returns
        -------
        ndarray of bool, shape (runs, n_attempts)
            ``True`` = the attempt succeeded; column 0 is all True (v0 = 0).
        """
        runs = check_count(runs, "runs")
        n = check_count(n_attempts, "n_attempts")
        T = check_T(T)
        gen = as_rng(rng, needed=self.random, model=self.name)
        out = np.ascontiguousarray(self._batch(runs, n, T, gen), dtype=bool)
        out[:, 0] = True
        return out

    def sample_run(
        self, n_attempts: int, *, T: float, rng: np.random.Generator | int | None = None,
        backend: str = "auto",
    ) -> np.ndarray:
        """One run's pattern: the row of a one-run :meth:`sample_batch`, drawn faster.

        The pattern equals ``sample_batch(1, n_attempts, T=T, rng=rng)[0]`` for the same
        generator state (a model with a one-run sampler of its own draws the same numbers
        in blocks; the others call :meth:`sample_batch`), but the generator may be left
        further advanced: give each run a stream of its own (a campaign's per-run
        ``SeedSequence``), and do not draw anything else from it afterwards.

        Parameters
        ----------
        n_attempts : int
            Attempts k = 0 .. n_attempts - 1 (>= 1).
        T : float
            Sampling period in seconds.
        rng : numpy.random.Generator or int, optional
            The run's own stream (an int seeds :func:`numpy.random.default_rng`).
        backend : {"auto", "numba", "numpy"}
            For a model with a compiled one-run sampler (the sustained attack):
            ``"numpy"`` runs the reference (scalar Python on the same draws),
            ``"numba"`` the compiled loop, ``"auto"`` (default) the compiled loop when
            numba imports. Every backend gives the same pattern.

        Returns
        -------
        ndarray of bool, shape (n_attempts,)
            ``True`` = the attempt succeeded; attempt 0 always succeeds.
        """
        n = check_count(n_attempts, "n_attempts")
        T = check_T(T)
        if backend not in ("auto", "numba", "numpy"):
            raise DosError(f"must be 'auto', 'numba' or 'numpy', got {backend!r}",
                           field="backend")
        gen = as_rng(rng, needed=self.random, model=self.name)
        one = getattr(self, "_run", None)
        if one is None:
            return self.sample_batch(1, n, T=T, rng=gen)[0]
        out = np.ascontiguousarray(one(n, T, gen, compiled=_compiled(backend)), dtype=bool)
        out[0] = True
        return out

    def sample(
        self, n_attempts: int, *, T: float, rng: np.random.Generator | int | None = None
    ) -> DosPattern:
        """Draw one pattern (the first row of a one-run :meth:`sample_batch`)."""
        T = check_T(T)
        row = self.sample_batch(1, n_attempts, T=T, rng=rng)[0]
        return DosPattern(row, T, self.name, self.params())

    def _batch(
        self, runs: int, n: int, T: float, rng: np.random.Generator | None
    ) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    # ----------------------------------------------------------------- figures
    def omega(self, T: float) -> int | None:
        """Bound Omega on consecutive losses that every pattern of the model obeys.

        This is Assumption A4's bound in attempts (``v_{l+1} - v_l <= Omega + 1``), or
        None when the model can produce arbitrarily long runs of losses.
        """
        raise NotImplementedError  # pragma: no cover - abstract

    def success_fraction(self, T: float) -> float | None:
        """Expected long-run fraction of the attempts that succeed, or None.

        What a horizon prediction divides the needed successful transmissions by to get
        the expected attempts. Models with a closed form override this; the default
        (a model without one, e.g. a user's own) is None.
        """
        return None

    # ----------------------------------------------------------------- JSON
    def params(self) -> dict[str, Any]:
        """The model's parameters, JSON-ready (no ``model`` key)."""
        return {
            f.name: to_jsonable(getattr(self, f.name), nan="keep")
            for f in fields(self)  # type: ignore[arg-type]
            if not f.name.startswith("_")
        }

    def to_dict(self) -> dict[str, Any]:
        """A ``[dos]`` spec table that :func:`make_dos_model` turns back into this model."""
        return {"model": self.name, **self.params()}

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, where: str = "dos") -> DosModel:
        """Inverse of :meth:`to_dict` (any model name; see :func:`make_dos_model`)."""
        return make_dos_model(d, where=where)
