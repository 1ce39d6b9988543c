"""The agent-model and gains sections of a report (linear plants from their numbers,
strict-feedback plants from the :class:`PlantEquations` the caller rendered)."""

from __future__ import annotations

import numpy as np

from zihdesign.report._latex import _lin_comb_latex, _poly_latex, fmt
from zihdesign.report._model import Cell, Formula, Matrix, Table

__all__: list[str] = []


class _PlantSections:
    """Mixin of the report builder: needs ``self.d`` (the design), ``self.math`` and
    ``self.equations``."""

    # ---------------------------------------------------------------- plant
    def plant_section(self) -> dict | None:
        plant = self.d.plant
        nf = self.d.extras.get("normal_form")
        if not plant and not nf:
            return None
        kind = (plant or {}).get("type") or ("linear" if plant and "A" in plant else
                                             "strict-feedback" if nf else None)
        if kind == "linear" or (plant and "A" in plant):
            return self._linear_plant(plant)
        return self._strict_feedback(plant or {}, nf)

    def _linear_plant(self, plant: dict) -> dict:
        A = np.atleast_2d(np.asarray(plant["A"], dtype=float))
        B = np.asarray(plant["B"], dtype=float).reshape(-1)
        r = A.shape[0]
        M = self.math
        formulas = [M.formula(r"x_i(k+1) = A\,x_i(k) + B\,u_i(k),\quad i = 1,\dots,N",
                              label="(99)")]
        mats = [Matrix("A", tuple(tuple(fmt(v, 8) for v in row) for row in A)),
                Matrix("B", tuple((fmt(v, 8),) for v in B))]
        tables = []
        eig = np.linalg.eigvals(A)
        eig = eig[np.lexsort((eig.imag, -np.abs(eig)))]
        tables.append(Table.make(("eigenvalue of A", "|λ|"),
                                 [(Cell(fmt(complex(v), 8), "num"), Cell(fmt(abs(v), 8), "num"))
                                  for v in eig],
                                 "Open-loop eigenvalues (spectral radius "
                                 f"{fmt(float(np.max(np.abs(eig))), 8)})."))
        canon = plant.get("canonical") or {}
        canon_formulas: list[Formula] = []
        canon_mats: list[Matrix] = []
        notes = []
        if "a" in canon:
            a = [float(v) for v in canon["a"]]
            canon_formulas.append(M.formula(r"\det(sI - A) = " + _poly_latex([1.0, *a[::-1]], "s"),
                                            label="(99)"))
            P = np.asarray(canon.get("P", np.eye(r)), dtype=float)
            if np.array_equal(P, np.eye(r)):
                notes.append("(A, B) is already in the controllable canonical form (99): P = I.")
            else:
                canon_formulas.append(M.formula(r"x^{c}_i = P\,x_i", label="(99)"))
                canon_mats.append(Matrix("P", tuple(tuple(fmt(v, 8) for v in row) for row in P)))
                if "A_c" in canon:
                    Ac = np.asarray(canon["A_c"], dtype=float)
                    canon_mats.append(Matrix("A_c", tuple(tuple(fmt(v, 8) for v in row) for row in Ac)))
        if plant.get("schur_stable"):
            notes.append("A is Schur stable: consensus is trivial with u = 0 (Section IV).")
        else:
            notes.append("A is not Schur stable: the agents need the protocol to agree.")
        return {"kind": "linear", "title": "Agent model: known linear agents (99)",
                "formulas": formulas, "matrices": mats, "tables": tables, "params": [],
                "canonical": {"title": "Controllable canonical form", "formulas": canon_formulas,
                              "matrices": canon_mats},
                "notes": notes, "T": plant.get("T")}

    def _strict_feedback(self, plant: dict, nf: dict | None) -> dict:
        M = self.math
        eq = self.equations
        notes: list[str] = list(eq.notes) if eq is not None else []
        if eq is not None and eq.equations:
            formulas = [M.formula(latex, text) for latex, text in eq.equations]
            params = [M.formula(latex, text) for latex, text in eq.parameters]
            nform = [M.formula(latex, text) for latex, text in eq.normal_form]
        else:  # nothing rendered for us: the equations verbatim (escaped by the templates)
            formulas = [Formula(None, f"d{name}/dt = {rhs}")
                        for name, rhs in (plant.get("equations") or {}).items()]
            params = [Formula(None, f"{name} = {fmt(law) if not isinstance(law, str) else law}")
                      for name, law in (plant.get("parameters") or {}).items()]
            params += [Formula(None, f"{name}(t) = {law}")
                       for name, law in (plant.get("signals") or {}).items()]
            nform = []
            if nf:
                for j, txt in enumerate(nf.get("rho", [])):
                    nform.append(Formula(None, f"rho{j + 1} = {txt}"))
                if nf.get("F"):
                    nform.append(Formula(None, f"d rho{len(nf.get('rho', []))}/dt = F + u, F = {nf['F']}"))
                for j, txt in enumerate(nf.get("F0", [])):
                    nform.append(Formula(None, f"zero dynamics {j + 1}: {txt}"))
        n_agents = plant.get("n_agents")
        desc = []
        if plant.get("states"):
            desc.append(("states", ", ".join(plant["states"])))
        if plant.get("zero_states"):
            desc.append(("zero dynamics", ", ".join(plant["zero_states"])))
        if plant.get("disturbances"):
            desc.append(("disturbances", ", ".join(plant["disturbances"])))
        if plant.get("input"):
            desc.append(("input", plant["input"]))
        if n_agents is not None:
            desc.append(("agents", f"i = 1..{n_agents}"))
        return {"kind": "strict-feedback",
                "title": "Agent model: uncertain strict-feedback agents (1)",
                "formulas": formulas, "matrices": [], "params": params,
                "tables": [Table.kv(desc, header=("", ""))] if desc else [],
                "canonical": {"title": "Normal form (32)", "formulas": nform, "matrices": []},
                "notes": notes}

    # ---------------------------------------------------------------- gains
    def gains_section(self) -> dict | None:
        p = self.d.parameters
        k = [float(v) for v in p.k]
        g = self.d.extras.get("gains") or {}
        if not k:
            return None
        r = len(k) + 1
        discrete = self.d.certificate.theorem == "3"
        linear = self.d.plant is not None and "A" in (self.d.plant or {})
        if linear:
            names = [rf"x^{{c}}_{{i{j}}}" for j in range(1, r + 1)]
            where = "canonical coordinates x^c = P x"
        elif self.d.plant is not None or self.d.extras.get("normal_form"):
            names = [rf"\rho_{{i{j}}}" for j in range(1, r + 1)]
            where = "normal-form coordinates"
        else:
            names = [rf"x_{{i{j}}}" for j in range(1, r + 1)]
            where = "the agents' coordinates"
        M = self.math
        formulas = [M.formula("h_i = " + _lin_comb_latex([*k, 1.0], names), label="(16)" if linear else "(2)")]
        # A~ of (132) is the companion matrix of lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1
        coeffs = [1.0, *k[::-1]]
        formulas.append(M.formula(r"\det(\lambda I - \tilde A) = " + _poly_latex(coeffs, r"\lambda"),
                                  label="(132)"))
        roots = np.roots(coeffs) if r > 1 else np.array([])
        rows = []
        for v in sorted(roots, key=lambda z: (-abs(z), z.imag)):
            v = complex(v)
            if discrete:
                ok = abs(v) < 1
                rows.append((Cell(fmt(v, 8), "num"), Cell(fmt(abs(v), 8), "num"),
                             Cell("yes" if ok else "no", "pass" if ok else "fail")))
            else:
                ok = v.real < 0
                rows.append((Cell(fmt(v, 8), "num"), Cell(fmt(v.real, 8), "num"),
                             Cell("yes" if ok else "no", "pass" if ok else "fail")))
        header = (("eigenvalue of Ã", "|λ|", "inside the unit circle") if discrete
                  else ("eigenvalue of Ã", "Re λ", "in the open left half-plane"))
        eig = Table.make(header, rows, ("Lemma 3 needs Ã Schur stable." if discrete
                                        else "Lemma 1 needs the polynomial Hurwitz."))
        info = [("k", fmt(k, 8)), ("coordinates", where),
                ("chosen by", g.get("method", "—") if g else "—")]
        if g.get("poles"):
            info.append(("poles", fmt([complex(*q) if isinstance(q, list) else q for q in g["poles"]], 8)))
        if g.get("criterion"):
            info.append((str(g["criterion"]), fmt(g.get("criterion_value"), 8)))
        return {"formulas": formulas, "table": Table.kv(info), "eigen": eig}
