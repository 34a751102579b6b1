"""A process-wide counter of changes to the settings a compiled agent step is specialized on.

:class:`~torch_aif.inference.fast.FastAgent` keys its compiled graphs on every
:class:`~torch_aif.inference.agent.AgentConfig` field and every goal's form and gains.
Rebuilding that key each step costs a few microseconds at batch 1 (a noticeable share of a
~50 us step), so the classes that hold those settings bump :data:`SETTINGS_EPOCH` on every
attribute assignment (:class:`CountsChanges`) and the agent rebuilds its key only when the
counter moved. Assignments are counted, not compared: setting a field to its old value costs
one key rebuild, never a recompile (the rebuilt key is equal).
"""
from __future__ import annotations

#: bumped by every attribute assignment on a :class:`CountsChanges` instance
SETTINGS_EPOCH = [0]


class CountsChanges:
    """Mixin: every ``obj.attr = value`` bumps :data:`SETTINGS_EPOCH` (also during ``__init__``)."""

    def __setattr__(self, name, value):
        SETTINGS_EPOCH[0] += 1
        object.__setattr__(self, name, value)
