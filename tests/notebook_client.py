"""nbclient's executor for the notebook tests, without the shell-channel echo that stalls it.

Why this exists (the notebook-04 stall, found with ``benchmarks/stress_notebook_widgets.py``):
nbclient mimics a front end for ``ipywidgets.Output`` (``interact`` uses one). For every output
the widget captures, its mimic (``nbclient.output_widget.OutputWidget.sync_state``) sends a
``comm_msg`` back to the kernel on the *shell* channel, from the IOPub handler, while the same
client is polling that shell socket for the cell's ``execute_reply``. jupyter_client's
``Session.send`` sends on a synchronous shadow of the asyncio socket; a libzmq send processes the
socket's pending commands, which drains the edge-triggered ``ZMQ_FD`` notification of a reply
that has just arrived, and pyzmq's asyncio poller, which never saw that send, is not woken. The
reply then sits in the socket until the poll's own timeout fires and its final ``poll(0)``
finds it: the cell "succeeds" after exactly the cell timeout, both processes idle meanwhile (600 s
with the old limit: the ten idle minutes of notebook 04, the only notebook with a widget).
Measured on this machine: with nbclient's own mimic, 5 of 50 executions of a six-``interact``
notebook stalled for the whole cell timeout; with :class:`HeadlessClient`, 0 of 200.

The fix here: capture the widget's outputs as nbclient does, but send nothing back. A headless
run has no view to keep in sync, and the kernel needs no echo. No shell request is then in
flight while a reply is awaited, which also keeps clear of the kernel-side race of ipykernel
7.0-7.3 (a request arriving while a reply is sent on the shell ROUTER strands there; fixed in
7.4, the lower bound in pyproject.toml).
"""

from __future__ import annotations

from typing import Any

from nbclient import NotebookClient
from nbclient.output_widget import OutputWidget


class _CapturingOutputWidget(OutputWidget):
    """nbclient's ``Output`` widget mimic minus the state echo on the shell channel."""

    def sync_state(self) -> None:  # the echo; see the module docstring
        return None


class HeadlessClient(NotebookClient):
    """A :class:`nbclient.NotebookClient` that records every shell send made while a reply is
    awaited (``sends_while_waiting``: the race above; must stay empty) and uses the capturing
    ``Output`` mimic (``echo_widgets=False``, the default; ``True`` restores nbclient's own)."""

    def __init__(self, nb, *, echo_widgets: bool = False, **kwargs: Any) -> None:
        super().__init__(nb, **kwargs)
        self.sends_while_waiting: list[str] = []
        if not echo_widgets:
            self.widget_registry["@jupyter-widgets/output"]["OutputModel"] = \
                _CapturingOutputWidget

    async def async_start_new_kernel_client(self):
        kc = await super().async_start_new_kernel_client()
        channel = kc.shell_channel
        send = channel.send

        def recording_send(msg: dict[str, Any]) -> None:
            task = getattr(self, "task_poll_for_reply", None)
            if task is not None and not task.done():
                self.sends_while_waiting.append(msg["header"]["msg_type"])
            send(msg)

        channel.send = recording_send
        return kc
