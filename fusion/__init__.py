"""The fusion center process (installed as ``activesense.fusion``): ``python -m
activesense.fusion.center``, spawned by the launcher."""
