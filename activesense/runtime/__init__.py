"""The distributed runtime: the only code that knows the wire.

- :mod:`~activesense.runtime.messages`: every message type, the msgpack codec, validation;
- :mod:`~activesense.runtime.keys`: every Zenoh key expression;
- :mod:`~activesense.runtime.bus`: Zenoh session set-up (router, clients), inboxes, liveliness;
- :mod:`~activesense.runtime.protocol`: the lockstep step protocol (who sends what, the waits);
- :mod:`~activesense.runtime.session`: the session step library (sim, robot, fusion, ring),
  called by the processes and by ``--inprocess`` alike; pure numerics, no I/O;
- :mod:`~activesense.runtime.inprocess`: a whole session in one process, the reference;
- :mod:`~activesense.runtime.scenario`: scenarios (TOML) as validated frozen dataclasses;
- :mod:`~activesense.runtime.mcaplog`, :mod:`~activesense.runtime.recorder`,
  :mod:`~activesense.runtime.summary`: session.mcap, its recorder process, reading it back;
- :mod:`~activesense.runtime.process`: what every process shares (flags, logging, signals).

Nothing is imported here: a process loads only what it uses (zenoh, scipy are slow to load).
"""
