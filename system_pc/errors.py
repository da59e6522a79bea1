"""The exception tree of the System-PC."""

from __future__ import annotations


class SystemPcError(Exception):
    """Base of every error raised by `system_pc`."""


class PerceptionConfigError(SystemPcError, ValueError):
    """Impossible perception settings (scan rows, camera geometry)."""


class AgentConfigError(SystemPcError, ValueError):
    """Impossible learning parameters (alpha, gamma, epsilon, number of actions)."""


class KnowledgeError(SystemPcError):
    """A knowledge base is damaged, foreign or of an unsupported schema. It is never overwritten."""


class ConfigError(SystemPcError, ValueError):
    """A malformed configuration file or option."""


class LearningError(SystemPcError, ValueError):
    """A learning call with impossible input (non-finite reward, negative state, bad neighbours)."""


class PerceptionInputError(SystemPcError, ValueError):
    """An image perception cannot use (wrong size, dtype or channels, an undecodable JPEG)."""


class SituationCapacityError(SystemPcError):
    """The situation database is full and its policy forbids merging a new situation."""
