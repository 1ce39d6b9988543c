"""A Design from a Problem: synthesis or certification of given parameters, then the ESO.

The unverified core of :func:`zihdesign.design` and :func:`zihdesign.check`, below the
simulation (which designs a problem when it is not given a design) and the verification
(which simulates a design).
"""

from __future__ import annotations

import math
from dataclasses import replace

from zihdesign._core.budget import Budget
from zihdesign.errors import SolverError, SpecError
from zihdesign.parameters import ProtocolParameters
from zihdesign.spec import dump_spec_toml, spec_hash
from zihdesign.synthesis import DEFAULT_MARGIN, synthesize
from zihdesign.theorems import certify, certify_family
from zihdesign.workflow._blocks import ChBound, EsoBlock, GainsBlock, Provenance, SolverInfo
from zihdesign.workflow._design import Design
from zihdesign.workflow._problem import Problem
from zihdesign.workflow._tuning import eso_design

__all__ = ["checked_design", "synthesis_on", "synthesized_design"]


def _fixed(problem: Problem) -> dict:
    d = problem.spec.design
    return {
        "K": problem.spec.network.quantizer_K,
        "c": None if d.c is None else float(d.c),
        "one_minus_gamma1": d.delta,
        "eps0": None if d.eps0 is None else float(d.eps0),
        "beta0": None if d.beta0 is None else float(d.beta0),
    }


def _plant_block(problem: Problem) -> dict | None:
    if problem.plant is None:
        return None
    out = problem.plant.to_dict()
    if problem.canonical is not None:
        out["canonical"] = problem.canonical.to_dict()
        out["schur_stable"] = bool(problem.plant.is_schur)
    return out


def _make_design(
    problem: Problem,
    params: ProtocolParameters,
    cert,
    synthesized,
    solver: dict,
    argv: list[str] | None,
    objective: dict | None = None,
    margin: float = 0.0,
) -> Design:
    given = problem.spec.initial.C_h if problem.spec.initial else None
    k_choice = problem.k_choice
    family = None
    if problem.family is not None:
        family = certify_family(
            params,
            problem.family,
            theorem=problem.theorem,
            C_h_true=problem.C_h_true,
            C_h_source=problem.C_h_source,
            margin=margin,
        )
    return Design(
        problem.spec.name,
        problem.spectrum,
        params,
        cert,
        tuple(synthesized),
        ChBound(
            params.C_h,
            "given" if given is not None else problem.C_h_source,
            problem.C_h_true,
            problem.C_h_source or None,
        ),
        SolverInfo.from_dict(solver),
        _plant_block(problem),
        gains=None if k_choice is None else GainsBlock.from_dict(k_choice),
        objective=objective or None,
        normal_form=problem.normal_form,
        provenance=Provenance.here(
            spec_hash(problem.spec), argv, spec_toml=dump_spec_toml(problem.spec)
        ),
        problem=problem,
        family=family,
    )


def _design_margin(section, override: float | None) -> float:
    if override is not None:
        m = float(override)
        if not 0 <= m <= 0.25:
            raise SpecError(f"must lie in [0, 0.25], got {override!r}", field="design.margin")
        return m
    return DEFAULT_MARGIN if section.margin is None else float(section.margin)


def synthesized_design(
    problem: Problem,
    *,
    objective: str | None = None,
    margin: float | None = None,
    argv: list[str] | None = None,
    progress: bool = False,
) -> Design:
    """What :func:`zihdesign.design` returns before any verification (see there)."""
    _refuse_optimize(problem)
    margin = _design_margin(problem.spec.design, margin)
    syn = synthesis_on(problem, problem.design_spectrum, objective=objective, margin=margin)
    params, cert, solver = syn.parameters, syn.certificate, syn.solver
    def recertify(p):
        return certify(p, problem.spectrum, theorem=problem.theorem,
                       C_h_true=problem.C_h_true, C_h_source=problem.C_h_source,
                       margin=margin)

    if problem.spectrum.method == "box" and problem.theorem != "1":
        # eps0 of (98) is each graph's own over a box (1 - (1-gamma1)/(c T lambda2)): the
        # certificate decides the implied one at every point, so none is recorded
        params = replace(params, eps0=None)
        cert = recertify(params)
    if problem.family is not None:
        # designed against the family's envelope; the design's own certificate is the
        # full graph's, and the family certificate checks every member (in _make_design).
        # Theorems 2/3: eps0 of (98) depends on each graph's lambda2 (a given eps0 is the
        # worst member's), so none is recorded: each graph is certified with its own.
        if problem.theorem != "1":
            params = replace(params, eps0=None)
        cert = recertify(params)
        solver = {**solver, "designed_for": "the link-failure family's envelope spectrum"}
    synthesized = tuple(n for n in syn.synthesized if n != "eps0" or params.eps0 is not None)
    out = _make_design(problem, params, cert, synthesized, solver, argv, syn.objective, margin)
    if problem.family is not None and not out.certified:
        raise SolverError(
            "the design synthesized for the link-failure family's envelope failed a member "
            f"certificate ({out.family.describe()}); status unknown"
        )
    out = _with_eso(problem, out, progress=progress)
    return out


def _refuse_optimize(problem: Problem) -> None:
    """Only :func:`zihdesign.design` / :func:`zihdesign.codesign` choose weights: any other
    path (check, simulate, campaigns, studies) would design on the weights as given."""
    if problem.spec.design.weights == "optimize":
        raise SpecError(
            'weights = "optimize" is carried out by `zihdesign design` / zihdesign.codesign; '
            "use the co-designed spec (Design.spec_toml()) or pass its design",
            field="design.weights",
        )


def synthesis_on(
    problem: Problem, spectrum, *, objective: str | None = None, margin: float | None = None
):
    """The synthesis of :func:`synthesized_design` run on ``spectrum`` instead of the
    problem's own (the weight co-design scores candidate graphs with it)."""
    fx = _fixed(problem)
    d = problem.spec.design
    objective = objective or d.objective
    return synthesize(
        spectrum,
        theorem=problem.theorem,
        T=float(problem.spec.network.T),
        C_h=problem.C_h,
        k=problem.k,
        beta0_margin=float(d.beta0_margin),
        margin=_design_margin(d, margin),
        objective=objective,
        precision=None if d.precision is None else float(d.precision),
        gamma1_max=None if d.gamma1_max is None else float(d.gamma1_max),
        rtol=float(d.rtol),
        C_h_true=problem.C_h_true,
        C_h_source=problem.C_h_source,
        **fx,
    )


def _check_tuning(problem: Problem, budget: Budget) -> None:
    """The eps line search simulates runs x horizon / T attempts per grid eps: bound it."""
    tun = problem.spec.tuning
    T = float(problem.spec.network.T)
    steps = math.ceil(float(tun.horizon) / T - 1e-9)
    given_eps = problem.spec.design.eps is not None
    budget.tuning(
        runs=int(tun.runs),
        steps=float(steps),
        agents=problem.spectrum.n,
        states=problem.states_per_agent,
        grid=1 if given_eps else len(tun.eps_grid),
    )


def _with_eso(problem: Problem, d: Design, *, progress: bool = False, tune: bool = True) -> Design:
    """Strict-feedback designs also carry the ESO: l, the saturation bounds M and eps.

    eps and M are not certified by the theorems (Remark 3): M comes from an NLP over
    the operating set plus simulated envelopes, eps from the seeded Monte-Carlo line
    search of docs/eso-tuning.md; both are reported in ``Design.eso``. With
    ``tune=False`` (:func:`check`) a spec without eps gets no ESO block.
    """
    if problem.plant_type != "strict-feedback":
        return d
    if not tune and problem.spec.design.eps is None:
        return d
    _check_tuning(problem, problem.budget)
    eso = eso_design(problem, d.parameters, progress=progress)
    return replace(d, eso=EsoBlock.from_dict(eso))


def checked_design(problem: Problem, *, argv: list[str] | None = None) -> Design:
    """What :func:`zihdesign.check` returns (see there)."""
    _refuse_optimize(problem)
    fx = _fixed(problem)
    missing = [name for name in ("K", "c", "beta0") if fx[name] is None]
    if fx["one_minus_gamma1"] is None:
        if problem.theorem != "1" and fx["eps0"] is not None and fx["c"] is not None:
            fx["one_minus_gamma1"] = (
                (1 - fx["eps0"])
                * fx["c"]
                * float(problem.spec.network.T)
                * problem.spectrum.lambda2
            )
        else:
            missing.append("gamma1")
    if missing:
        where = {"K": "network.K"}.get(missing[0], f"design.{missing[0]}")
        raise SpecError(
            f"certify needs every parameter; missing: {', '.join(missing)} "
            "(run `zihdesign design` to synthesize them)",
            field=where,
        )
    params = ProtocolParameters(
        T=float(problem.spec.network.T),
        K=int(fx["K"]),
        c=fx["c"],
        one_minus_gamma1=fx["one_minus_gamma1"],
        beta0=fx["beta0"],
        C_h=problem.C_h,
        k=problem.k,
        eps0=fx["eps0"] if problem.theorem != "1" else None,
    )
    if problem.theorem == "1" and fx["eps0"] is not None:
        raise SpecError("eps0 belongs to Theorems 2 and 3", field="design.eps0")
    margin = problem.spec.design.margin
    cert = certify(
        params,
        problem.spectrum,
        theorem=problem.theorem,
        C_h_true=problem.C_h_true,
        C_h_source=problem.C_h_source,
        margin=0.0 if margin is None else float(margin),
    )
    out = _make_design(
        problem, params, cert, (), {}, argv, margin=0.0 if margin is None else float(margin)
    )
    return _with_eso(problem, out, tune=False)
