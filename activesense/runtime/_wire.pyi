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

class MailCore:
    """The mailbox's hot path (mailbox.Mailbox's base; mailbox.PyMailbox is its reference)."""

    codec: Any
    box: Any
    _kept: dict[tuple[Any, ...], list[Any]]
    _seen: dict[int, dict[tuple[Any, ...], bytes]]
    _n_kept: int
    floor: int
    ahead: int | None
    window: int | None
    max_kept: int
    joining: bool
    _decode: Any
    def put(self, key: Any, payload: Any) -> Any: ...
    def _take_in(self, deadline: float) -> bool: ...
    def wait(self, cls: Any, step: int, senders: Any, deadline: float) -> dict[str, Any]: ...
    def wait_one(self, cls: Any, step: int, sender_name: str, deadline: float) -> Any: ...
    def next(self, cls: Any, step: int, senders: Any, deadline: float) -> Any: ...
