"""ActiveSense: active sensing with teams of mobile robots.

The numerical library (``estimation``, ``tracking``, ``formation``, ``cl``) and the runtime
(``runtime``) of the dissertation in shared/seed/: active formation control (Ch. 2), active
target tracking (Ch. 3, 4) and cooperative localization (Ch. 5).
"""

__version__ = "0.1.0"
