"""Types of the compiled decoder (activesense/runtime/_wire.c)."""

from typing import Any

class Decoder:
    def __init__(
        self,
        plans: list[tuple[str, type, tuple[str, ...], tuple[Any, ...]]],
        envelope: type,
        session: str,
        members: frozenset[str] | None,
        robots: list[int] | None,
        landmarks: int | None,
        max_step: int | None,
        max_payload: int | None,
    ) -> None: ...
    def decode(
        self,
        payload: object,
        expected: type | tuple[type, ...] | None,
        step: int | None,
        min_step: int | None,
        max_step: int | None,
        body: bool,
    ) -> Any: ...
    def types(self) -> list[str]: ...

class Encoder:
    def __init__(self, plans: list[tuple[str, type, tuple[str, ...], tuple[Any, ...]]]) -> None: ...
    def encode(self, msg: object, session: str, step: int, stamp: int, sender: str) -> Any: ...
