"""bench mpc_casadi: compiled node functions (a tiny one: CI compiles no real OCP)."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from bench.mpc_casadi import compile_functions


def _tiny_stage() -> ca.Function:
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p")
    cost = (x[0] - p) ** 2 + ca.sin(x[1]) ** 2 + u**2
    x_next = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u * ca.cos(x[0]))
    return ca.Function("tiny_stage", [x, u, p], [cost, x_next], {"is_diff_in": [True, True, False]})


def test_compiled_function_and_derivatives_match_and_are_cached(tmp_path: Path) -> None:
    f = _tiny_stage()
    first = compile_functions([f], tmp_path)
    assert first.library.exists() and first.compile_s > 0.0
    again = compile_functions([f], tmp_path)
    assert again.library == first.library and again.compile_s == 0.0
    (g,) = again.functions
    args = [np.array([0.3, -0.2]), 0.5, 0.1]
    for a, b in zip(f(*args), g(*args), strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-14)
    # The exact Hessian of a one-stage NLP through the compiled second derivatives.
    w = ca.MX.sym("w", 3)
    cost, x_next = g(w[:2], w[2], 0.1)
    lam = ca.MX.sym("lam", 2)
    hess = ca.Function("h", [w, lam], [ca.hessian(cost + ca.dot(lam, x_next), w)[0]])
    ws, lams = ca.SX.sym("w", 3), ca.SX.sym("lam", 2)
    cost_s, x_next_s = f(ws[:2], ws[2], 0.1)
    hess_s = ca.Function("hs", [ws, lams], [ca.hessian(cost_s + ca.dot(lams, x_next_s), ws)[0]])
    point = (np.array([0.3, -0.2, 0.5]), np.array([1.0, -2.0]))
    np.testing.assert_allclose(
        np.asarray(hess(*point)), np.asarray(hess_s(*point)), rtol=1e-12, atol=1e-14
    )
