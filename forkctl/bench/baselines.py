"""Built-in trivial policies: references for the protocol and for tests."""

from __future__ import annotations

from collections.abc import Sequence

from forkctl.types import Command, Observation


class StopPolicy:
    """Never moves. Every run times out: the zero line of any result table."""

    uses_image = False

    def reset(self) -> None:
        pass

    def act(self, observation: Observation) -> Command:
        return Command.stop()


class ScriptedPolicy:
    """Plays a fixed list of commands, then stops: open-loop tests and demonstrations."""

    def __init__(self, commands: Sequence[Command]) -> None:
        self.commands = list(commands)
        self._index = 0

    def reset(self) -> None:
        self._index = 0

    def act(self, observation: Observation) -> Command:
        if self._index >= len(self.commands):
            return Command.stop()
        command = self.commands[self._index]
        self._index += 1
        return command
