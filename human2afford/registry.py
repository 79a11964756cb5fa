"""Implementations of one role, registered by name: the stages' backends, the hand estimators, the
trainer's encoders. The pipeline's lowest layer (it needs only the config's error)."""
from __future__ import annotations

from human2afford.config import ConfigError


class Registry:
    """Implementations of one role by name (a stage's backends; ``noun="estimator"`` for the hand
    estimators); an unknown name lists the known ones (with ``auto`` where a stage picks)."""

    def __init__(self, stage: str, noun: str = "backend", auto: bool = True):
        self.stage, self.noun, self.auto = stage, noun, auto
        self._backends: dict[str, type] = {}

    def register(self, name: str):
        def decorate(cls: type) -> type:
            if name in self._backends:
                raise ValueError(f"{self.stage} {self.noun} {name!r} registered twice")
            cls.name = name
            self._backends[name] = cls
            return cls
        return decorate

    def names(self) -> list[str]:
        return list(self._backends)

    def get(self, name: str) -> type:
        try:
            return self._backends[name]
        except KeyError:
            known = ", ".join((["auto"] if self.auto else []) + list(self._backends))
            raise ConfigError(f"unknown {self.stage} {self.noun} {name!r}; known: {known}") from None
