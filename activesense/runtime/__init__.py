"""The distributed runtime: the wire, and only the wire (no numerical formula lives here).

What a step computes is :mod:`activesense.roles` (one module per role: sim, robot, fusion,
ring, the robots' strategies), whose maths is the numerical packages'. Here:

- :mod:`~activesense.runtime.messages`: every message type, the msgpack codec, validation;
- :mod:`~activesense.runtime.keys`: every Zenoh key expression;
- :mod:`~activesense.runtime.bus`: Zenoh session set-up (router, clients), inboxes, liveliness;
- :mod:`~activesense.runtime.protocol`: the lockstep step protocol (who sends what, the waits);
- :mod:`~activesense.runtime.scenario`: scenarios (TOML) as validated frozen dataclasses;
- :mod:`~activesense.runtime.mcaplog`, :mod:`~activesense.runtime.recorder`,
  :mod:`~activesense.runtime.summary`: session.mcap, its recorder process, reading it back;
- :mod:`~activesense.runtime.process`: what every process shares (flags, logging, signals);
- :mod:`~activesense.runtime.inprocess`: a whole session in one process, the reference: the
  roles' calls with the wire's messages, logged as a distributed session logs them, with no
  Zenoh in between (``activesense run --inprocess``).

Nothing is imported here: a process loads only what it uses (zenoh, scipy are slow to load).
"""
