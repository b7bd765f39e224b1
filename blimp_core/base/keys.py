"""The engine of every configuration file: a `Key` (type, default, range, choices, a doc line), the
check of one table against its keys, and `ConfigError`, which names the file, the key and what was
expected."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

REQUIRED = object()
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")


class ConfigError(ValueError):
    """A deployment file (or an override) that must not start anything."""


@dataclass(frozen=True)
class Key:
    """One key of a section: its type, default and allowed values."""

    type: type
    default: Any = REQUIRED
    choices: tuple = ()
    lo: float | None = None
    hi: float | None = None
    item: type | None = None  # item type of a list
    doc: str = ""
    length: int | None = None  # items a list must have
    per_vehicle: bool = False  # a string, or a table of them by vehicle (one for each: vehicle_value)

    def expected(self) -> str:
        if self.per_vehicle:
            return "a string, or a table of strings by vehicle (v1 = \"...\")"
        if self.choices:
            one_of = "one of " + ", ".join(repr(c) for c in self.choices)
            return f"a list, each item {one_of}" if self.type is list else one_of
        count = f"{self.length} " if self.length is not None else ""
        name = {str: "a string", int: "an integer", float: "a number", bool: "true or false",
                list: f"a list of {count}{_TYPE_WORDS.get(self.item, 'values')}", dict: "a table"}[self.type]
        if self.lo is not None and self.hi is not None:
            name += f" in [{self.lo}, {self.hi}]"
        elif self.lo is not None:
            name += f" >= {self.lo}"
        return name

    def check(self, value: Any) -> Any:
        """The value, normalised (int -> float where a number is expected), or None if invalid."""
        if self.per_vehicle and isinstance(value, dict):
            return value if all(isinstance(v, str) for v in value.values()) else None
        if self.type is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return None
            value = float(value)
        elif self.type is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return None
        elif self.type is list:
            if not isinstance(value, list):
                return None
            items = []
            for item in value:
                item = Key(self.item, choices=self.choices).check(item) if self.item else item
                if item is None:
                    return None
                items.append(item)
            return items if self.length is None or len(items) == self.length else None
        elif not isinstance(value, self.type):
            return None
        if self.choices and value not in self.choices:
            return None
        if self.lo is not None and value < self.lo:
            return None
        if self.hi is not None and value > self.hi:
            return None
        return value


_TYPE_WORDS = {str: "strings", float: "numbers", int: "integers", bool: "booleans"}


def validate_table(table: dict[str, Any], keys: dict[str, Key], label: str) -> dict[str, Any]:
    for key in table:
        if key not in keys:
            known = ", ".join(sorted(keys)) or "none"
            raise ConfigError(f"{label}: unknown key {key!r} (known: {known})")
    out = {}
    for key, spec in keys.items():
        if key not in table:
            if spec.default is REQUIRED:
                raise ConfigError(f"{label} {key}: missing, expected {spec.expected()}")
            out[key] = list(spec.default) if isinstance(spec.default, list) else spec.default
            continue
        value = spec.check(table[key])
        if value is None:
            raise ConfigError(f"{label} {key}: expected {spec.expected()}, got {table[key]!r}")
        out[key] = value
    return out
