"""The robot-side processes (installed as ``activesense.agents``): ``robot`` (one per robot),
``sim`` (stands in for the hardware), ``mrclam`` (plays a MR.CLAM dataset), ``replay`` (plays a
recorded session). Each is ``python -m activesense.agents.NAME``, spawned by the launcher."""
