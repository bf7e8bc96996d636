"""A Jupyter kernel client that knows when a kernel is ready, instead of waiting for silence.

jupyter_client decides that a new kernel is ready (``KernelClient.wait_for_ready``) by
asking it for ``kernel_info`` until the reply comes, checking that IOPub is connected by
waiting up to 0.2 s for any IOPub message, and then "flushing" IOPub: reading until 0.2 s
pass with no message. That last wait costs every kernel 0.2 s or more, however fast it
started -- about 0.2 s of each notebook's 0.8 s kernel start in ``make report``.

:class:`HandshakeKernelClient` replaces the guess with the kernel protocol's own handshake:
it sends ``kernel_info_request`` and is ready when it holds, for one request, both the shell
reply *and* the IOPub ``status: idle`` message whose parent is that request. A kernel
publishes that ``idle`` after it has handled the request, so both channels are then proven
connected and the request is done. If IOPub was not connected yet (a subscription reaches
the kernel some time after the connection starts, and what it published before is lost), no
``idle`` comes: the request is sent again, as jupyter_client does, until one arrives.

Messages of the handshake that arrive later (the replies to repeated requests, their
``busy``/``idle``, ipykernel's ``iopub_welcome``) have the handshake's requests as parent,
or none: nbclient, which matches every message of a cell by its parent, never attributes
them to a cell.

:class:`HandshakeKernelManager` is nbclient's default manager (``AsyncKernelManager``) with
this client; :func:`nite.pipeline.build.execute` passes it to papermill
(``kernel_manager_class``). It starts cold and warm kernels alike.
"""

from __future__ import annotations

import asyncio
import time
from queue import Empty

import zmq
import zmq.asyncio
from jupyter_client import AsyncKernelManager
from jupyter_client.asynchronous import AsyncKernelClient
from traitlets import DottedObjectName, Type

__all__ = ["HandshakeKernelClient", "HandshakeKernelManager", "NO_REPLY_RETRY",
           "NO_IDLE_RETRY"]

#: seconds without a reply after which ``kernel_info`` is asked again (jupyter_client's 1 s)
NO_REPLY_RETRY = 1.0
#: seconds after a reply without its IOPub ``idle`` (IOPub not connected yet) after which
#: ``kernel_info`` is asked again; a connected IOPub delivers it within milliseconds
NO_IDLE_RETRY = 0.05


async def _received(channel, ready: dict):
    """The message ``channel`` holds if the poll found it readable, else None."""
    if channel.socket not in ready:
        return None
    try:
        return await channel.get_msg(timeout=0)
    except Empty:
        return None


class HandshakeKernelClient(AsyncKernelClient):
    """An asynchronous kernel client whose :meth:`wait_for_ready` ends at the kernel's
    ``kernel_info`` reply and the IOPub ``idle`` of the same request, with no silence wait."""

    async def _async_wait_for_ready(self, timeout: float | None = None) -> None:
        """Wait until the kernel has answered one ``kernel_info_request`` on shell and
        published that request's ``status: idle`` on IOPub.

        Parameters
        ----------
        timeout : float, optional
            Seconds to wait in all (default: no limit).

        Raises
        ------
        RuntimeError
            The kernel died, or did not answer within ``timeout`` (jupyter_client's
            messages).
        """
        limit = float("inf") if timeout is None else float(timeout)
        deadline = time.monotonic() + limit

        from jupyter_client.manager import KernelManager

        if not isinstance(self.parent, KernelManager):
            # not started by a manager (no process to watch): wait for heartbeats first,
            # as jupyter_client does
            while not await self._async_is_alive():
                if time.monotonic() > deadline:
                    raise RuntimeError("Kernel didn't respond to heartbeats in "
                                       f"{limit:g} seconds and timed out")
                await asyncio.sleep(0.05)

        shell, iopub = self.shell_channel, self.iopub_channel
        poller = zmq.asyncio.Poller()
        poller.register(shell.socket, zmq.POLLIN)
        poller.register(iopub.socket, zmq.POLLIN)
        asked: set[str] = set()
        replies: dict[str, dict] = {}
        idle: set[str] = set()
        ask_at = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= ask_at:
                if asked and not await self._async_is_alive():
                    raise RuntimeError("Kernel died before replying to kernel_info")
                if now > deadline:
                    raise RuntimeError(f"Kernel didn't respond in {limit:g} seconds")
                asked.add(self.kernel_info())
                ask_at = now + (NO_IDLE_RETRY if replies else NO_REPLY_RETRY)
            wait = max(0.0, min(ask_at, deadline + 1e-3) - time.monotonic())
            ready = dict(await poller.poll(int(wait * 1000) + 1))
            msg = await _received(shell, ready)
            if msg is not None and msg["msg_type"] == "kernel_info_reply" and \
                    msg["parent_header"].get("msg_id") in asked:
                if not replies:                  # IOPub has milliseconds to follow
                    ask_at = time.monotonic() + NO_IDLE_RETRY
                replies[msg["parent_header"]["msg_id"]] = msg
            msg = await _received(iopub, ready)
            if msg is not None and msg["msg_type"] == "status" and \
                    msg["content"].get("execution_state") == "idle" and \
                    msg["parent_header"].get("msg_id") in asked:
                idle.add(msg["parent_header"]["msg_id"])
            done = [m for m in replies if m in idle]
            if done:
                self._handle_kernel_info_reply(replies[done[0]])
                return

    wait_for_ready = _async_wait_for_ready


class HandshakeKernelManager(AsyncKernelManager):
    """nbclient's kernel manager (``AsyncKernelManager``) whose clients are
    :class:`HandshakeKernelClient`."""

    # both: jupyter_client creates clients with client_factory, whose default is a class
    # named in the trait (not derived from client_class); setting client_class sets it
    client_class = DottedObjectName("nite.pipeline.kernelclient.HandshakeKernelClient",
                                    config=True)
    client_factory = Type(HandshakeKernelClient, klass=AsyncKernelClient, config=True)

    @property
    def ipykernel(self) -> bool:
        """Whether the kernel is ipykernel: jupyter_client knows it only by the names
        ``python``/``python3``; here also by the kernelspec's command (ipykernel's launcher, or
        the project's, :mod:`nite.pipeline.warmkernel`, which runs ipykernel).

        nbclient then starts it with ``--HistoryManager.hist_file=:memory:`` (its
        ``ipython_hist_file``): IPython keeps the cells' history in memory instead of in the
        user's ``~/.ipython`` database, whose commits took 30 ms of each kernel's start, and
        which every build grew with every cell it ran.
        """
        if super().ipykernel:
            return True
        try:
            argv = list(self.kernel_spec.argv) if self.kernel_spec is not None else []
        except Exception:                # noqa: BLE001 - no spec: not known to be ipykernel
            return False
        return any(a in ("ipykernel_launcher", "ipykernel", "nite.pipeline.warmkernel")
                   for a in argv)
