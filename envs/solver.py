"""MJX's constraint solver with fixed-trip, unrolled loops: no data-dependent loop or branch in a physics step.

``mjx.solve`` runs its solver iterations in a ``lax.while_loop`` (exit on tolerance) and each line search as a
scan of ``lax.cond`` (no-ops once converged). On a GPU every trip of a while loop, and every unbatched ``cond``,
hands its predicate to the host before the next kernel can launch; 25 substeps × (5 iterations + 5 × 8 line
search steps) make about 1,150 such waits per control step of one environment, which matches its measured
latency (~110 ms on an H100; benchmarks/NOTES.md). ``solve`` here takes every trip (``iterations`` and
``ls_iterations``, unrolled) and keeps converged values with selects, so its result is MJX's bit for bit where MJX
stops early (the same arithmetic, the converged trips discarded) and the step is one straight-line computation.

It uses MJX 3.8's solver internals (``Context``, ``_linesearch``, ``_update_constraint``, ``_update_gradient``,
``_rescale``); the test suite checks it against ``mjx.solve``.
"""
from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import mujoco
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src import solver as mjx_solver
from mujoco.mjx._src.types import DisableBit, SolverType


def _where(pred, new, old):
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), new, old)


def _unrolled_while(cond_fun, body_fun, init_val, max_iter: int):
    """MJX's ``_while_loop_scan`` (``max_iter`` trips, no-ops once ``cond_fun`` fails) as straight-line code."""
    val, go = init_val, cond_fun(init_val)
    for _ in range(max_iter):
        new = body_fun(val)
        val, go = _where(go, new, val), go & cond_fun(new)
    return val


@contextlib.contextmanager
def _unrolled_line_search():
    """While tracing: MJX's line search takes its trips through ``_unrolled_while``."""
    original = mjx_solver._while_loop_scan
    mjx_solver._while_loop_scan = _unrolled_while
    try:
        yield
    finally:
        mjx_solver._while_loop_scan = original


def solve(m, d):
    """``mjx.solve(m, d)`` with every solver and line-search trip taken (see the module docstring)."""
    def converged(ctx) -> jax.Array:
        improvement = mjx_solver._rescale(m, ctx.prev_cost - ctx.cost)
        gradient = mjx_solver._rescale(m, mjx_math.norm(ctx.grad))
        return (improvement < m.opt.tolerance) | (gradient < m.opt.tolerance)

    def iteration(ctx):
        ctx = mjx_solver._linesearch(m, d, ctx)
        prev_grad, prev_mgrad = ctx.grad, ctx.Mgrad
        ctx = mjx_solver._update_constraint(m, d, ctx)
        ctx = mjx_solver._update_gradient(m, d, ctx)
        if m.opt.solver == SolverType.NEWTON:
            search = -ctx.Mgrad
        else:  # Polak-Ribière, as MJX
            beta = jnp.dot(ctx.grad, ctx.Mgrad - prev_mgrad)
            beta = jnp.maximum(0, beta / jnp.maximum(mujoco.mjMINVAL, jnp.dot(prev_grad, prev_mgrad)))
            search = -ctx.Mgrad + beta * ctx.search
        return ctx.replace(search=search, solver_niter=ctx.solver_niter + 1)

    qacc = d.qacc_smooth
    if not m.opt.disableflags & DisableBit.WARMSTART:
        warm = mjx_solver.Context.create(m, d.replace(qacc=d.qacc_warmstart), grad=False)
        smooth = mjx_solver.Context.create(m, d.replace(qacc=d.qacc_smooth), grad=False)
        qacc = jnp.where(warm.cost < smooth.cost, d.qacc_warmstart, d.qacc_smooth)
    d = d.replace(qacc=qacc)
    with _unrolled_line_search():
        ctx = mjx_solver.Context.create(m, d)
        # MJX's loop: the first trip always runs (for iterations > 1 its test is on the fresh context), then
        # while not converged; ``go`` is that test, carried as data.
        go = jnp.bool_(True) if m.opt.iterations == 1 else ~converged(ctx)
        for _ in range(m.opt.iterations):
            new = iteration(ctx)
            ctx, go = _where(go, new, ctx), go & ~converged(new)
    return d.tree_replace({"qfrc_constraint": ctx.qfrc_constraint, "qacc": ctx.qacc,
                           "_impl.efc_force": ctx.efc_force})
