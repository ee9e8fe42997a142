"""The naive baseline controller (ARCHITECTURE §8): a spring (stiffness k, damping against
the node's velocity relative to the pilot) pulling each node straight at its target."""

from __future__ import annotations

import numpy as np

from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.options import ControlOptions
from heartsteer.control.records import Attempt, Effort, Recorder
from heartsteer.control.window import Group, probe_response
from heartsteer.dynamics.model import Model, State


def run_naive_group(stepper: ResponseStepper, model: Model, group: Group, options: ControlOptions, state: State,
                    records: Recorder, h: float) -> Attempt:
    """The naive baseline over one window group: ``f = k (q_d - q) - c (v - v_pilot)``.

    ``k`` is ``naive.stiffness`` or ``m_eff (2π / W)²`` (one oscillation per window,
    m_eff from the step's own matrix); ``c`` is ``naive.damping_ratio`` times
    critical, ``2 sqrt(k m_eff)``. The force is spread like the locally optimal
    controller's and applied exactly (same response solve).
    """
    st = state.copy()
    P, n = group.n_paths, model.n_nodes
    x = np.zeros((n, 3))
    effort = Effort()
    end_q = np.zeros((P, 3))
    k0 = group.window.start
    iterations = []
    W = np.maximum(group.end - group.start, 1) * h
    stiff = damp = None
    pilot_v = np.diff(group.pilot, axis=0) / h
    for k in range(group.n_steps):
        pred = stepper.predict(st, h)
        iterations.append(stepper.integ.last_iterations)
        if stiff is None:
            G = probe_response(stepper, model, group, options).blocks
            m_eff = stepper.a ** 2 / np.maximum(np.trace(G, axis1=1, axis2=2) / 3.0, 1e-300)
            stiff = np.full(P, options.naive.stiffness) if options.naive.stiffness else m_eff * (2 * np.pi / W) ** 2
            damp = options.naive.damping_ratio * 2.0 * np.sqrt(stiff * m_eff)
        active = (group.start <= k) & (k < group.end) & (group.weight > 0)
        forces = None
        if active.any():
            c = group.node
            e = np.einsum("pij,pj->pi", group.proj, group.target - st.q[c])
            vrel = np.einsum("pij,pj->pi", group.proj, st.v[c] - pilot_v[k])
            f = np.where(active[:, None], stiff[:, None] * e - damp[:, None] * vrel, 0.0)
            forces = np.asarray(group.spread @ f)
            stepper.respond(forces, x)
            stepper.apply(pred, x)
            stepper.check(pred)
            effort.add(forces, h)
        st = pred
        records.add(k0 + k + 1, st, forces, controlled=True)
        due = np.flatnonzero(group.end == k + 1)
        end_q[due] = st.q[group.node[due]]
    due = np.flatnonzero(group.end == 0)
    end_q[due] = state.q[group.node[due]]
    attempt = Attempt(records=records, state=st, end_q=end_q, effort=effort, iterations=iterations)
    return attempt.finish(group)
