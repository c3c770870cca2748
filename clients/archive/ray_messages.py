"""What Ray itself prints on the driver while an archive runs, kept off our output and summed up.

Ray's driver prints the cluster's error messages (a task retried after its node died, a node
marked dead, workers slow to start) on its stdout, each line prefixed ``(raylet)``, from a thread
of its own that ``log_to_driver=False`` does not stop. They would land between the progress bar
and the summary table. :class:`RayMessages` takes them while the cluster is connected (stdout is
redirected to it: the driver prints nothing else there while the tasks run) and gives a summary
for the table's foot ("Ray retried 1 task ... lost node worker-2") and their full text for a log
file.
"""

from __future__ import annotations

import contextlib
import io
import re

_COLOUR = re.compile(r"\x1b\[[0-9;]*m")
# The start of a message: "(raylet) ", or "(pid=..., ip=...) " from a worker.
_START = re.compile(r"^\([^)\n]*\) ", re.M)
_RETRIED = re.compile(r"^Task (\S+) failed\. There (?:are|is) (\d+) retr(?:ies|y) remaining")
_LOST = re.compile(r"node id: ([0-9a-f]+) and address: \S+ and node name: (\S+) has been marked dead")
NODE_ID = 12  # digits of a node id in the summary, as in the node table


class RayMessages:
    """``with messages.captured(): ...`` takes what is printed on stdout meanwhile (Ray's
    messages); then :attr:`text` (colours removed), :meth:`messages` and :meth:`summary`."""

    def __init__(self) -> None:
        self._buffer = io.StringIO()

    @contextlib.contextmanager
    def captured(self):
        with contextlib.redirect_stdout(self._buffer):
            yield self

    @property
    def text(self) -> str:
        return _COLOUR.sub("", self._buffer.getvalue())

    def messages(self) -> list[str]:
        """Each message, its prefix removed (a message may span lines)."""
        text = self.text
        starts = [match.start() for match in _START.finditer(text)]
        if not starts:
            return [text.strip()] if text.strip() else []
        chunks = [text[: starts[0]]] + [text[a:b] for a, b in zip(starts, [*starts[1:], len(text)])]
        return [_START.sub("", chunk, count=1).strip() for chunk in chunks if chunk.strip()]

    def summary(self) -> list[str]:
        """A line each for the retries, the nodes lost and the other messages; none if Ray said nothing."""
        retried, lost, other = 0, {}, 0
        for message in self.messages():
            if _RETRIED.match(message):
                retried += 1
            elif found := _LOST.search(message):
                lost[found.group(2)] = found.group(1)
            else:
                other += 1
        lines = []
        if retried:
            lines.append(f"Ray retried {retried} task{'s' * (retried != 1)} whose worker or node was lost")
        if lost:
            nodes = ", ".join(f"{name} ({node[:NODE_ID]})" for name, node in lost.items())
            lines.append(f"Ray lost node{'s' * (len(lost) != 1)} {nodes}")
        if other:
            lines.append(f"Ray printed {other} other message{'s' * (other != 1)}")
        return lines
