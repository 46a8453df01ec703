"""The one kind of error a world raises for its user's settings, so every front end can say it in one line.

``make_env`` raises ``ScenarioError`` (a ``ValueError``) for an unknown scenario, an argument the scenario
does not take, and any value its constructor refuses; ``MapError`` (a map that cannot be used) is one.
`tdec` prints it in one line and exits 2; the world and trainer nodes refuse to start with it in one line.
"""

from __future__ import annotations


class ScenarioError(ValueError):
    """Settings a scenario refuses: the message says what is wrong and what is accepted."""
