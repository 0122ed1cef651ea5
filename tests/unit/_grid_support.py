"""A decoded message as the signal grid reads it: a type, fields and the autopilot's ids."""

from __future__ import annotations


class Message:
    def __init__(self, kind: str, **fields: float) -> None:
        self._kind = kind
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self._kind

    def get_srcSystem(self) -> int:
        return 1

    def get_srcComponent(self) -> int:
        return 1
