"""The per-step logic of a session, one module per role; the processes (agents/, fusion/) and
the in-process run call the same functions, which is how the two agree to the last bit.

A step k (docs/architecture.md):

1. :mod:`~activesense.roles.sim` -- the sim's odometry (k-1 -> k) and measurements at k;
2. :mod:`~activesense.roles.robot` -- robot i's own pose EKF over its odometry ticks;
3. :mod:`~activesense.roles.fusion` -- joint propagation, CL update, the target's Schmidt
   update and prediction, ring set-up;
4. :mod:`~activesense.roles.ring` -- the Gauss-Seidel ring (Algorithm 2), turn by turn;
5. :mod:`~activesense.roles.strategies` -- each robot's next position by its behaviour; the
   sim moves the truth: step k+1.

Each role's functions take a small frozen parameter object (:mod:`~activesense.roles.params`,
``X.from_scenario(scn)``), not the whole Scenario. No formula lives here: the maths is
:mod:`activesense.estimation`, :mod:`activesense.cl`, :mod:`activesense.tracking` and
:mod:`activesense.formation`; nothing here knows the wire (:mod:`activesense.runtime`
imports the roles, never the reverse: tests/unit/test_purity.py). The in-process twin is
:mod:`activesense.runtime.inprocess`; :mod:`~activesense.roles.warmup` runs each role's calls
once before a session's clock starts.

Nothing is imported here: a process loads only what it uses.
"""
