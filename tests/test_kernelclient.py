"""nite.pipeline.kernelclient: a kernel is ready at its kernel_info handshake (shell reply and
IOPub idle of one request), the handshake's messages reach no cell, IOPub connecting late is
retried, a dead kernel is reported, and IPython's history stays in memory."""

import asyncio
import os

import nbformat
import pytest
from jupyter_client import AsyncKernelManager
from nbclient import NotebookClient

from nite.pipeline import build, kernelclient
from nite.pipeline.kernelclient import HandshakeKernelClient, HandshakeKernelManager
from nite.pipeline.warmkernel import ENV

CELLS = ["print('first')\n21 * 2",
         "import sys\nprint(get_ipython().history_manager.hist_file, file=sys.stderr)"]


@pytest.fixture
def kernel_name(tmp_path, monkeypatch):
    """The project's kernel, cold (no zygote), from a kernelspec folder of the test's own."""
    monkeypatch.setenv("JUPYTER_PATH", os.environ.get("JUPYTER_PATH", ""))
    monkeypatch.delenv(ENV, raising=False)
    return build.ensure_kernel(tmp_path / "jupyter")


def _notebook():
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(src) for src in CELLS]
    return nb


def test_a_notebook_runs_on_a_handshake_kernel_and_its_first_cell_holds_only_its_outputs(
        kernel_name, tmp_path):
    clients = []
    client = NotebookClient(_notebook(), kernel_name=kernel_name,
                            kernel_manager_class=HandshakeKernelManager,
                            resources={"metadata": {"path": str(tmp_path)}},
                            on_notebook_start=lambda notebook: clients.append(type(client.kc)))
    nb = client.execute()
    assert clients == [HandshakeKernelClient]          # nbclient used the handshake client
    first = [{k: v for k, v in o.items() if k != "metadata"} for o in nb.cells[0].outputs]
    assert first == [{"output_type": "stream", "name": "stdout", "text": "first\n"},
                     {"output_type": "execute_result", "execution_count": 1,
                      "data": {"text/plain": "42"}}]
    # nbclient starts an ipykernel with its history in memory: the user's ~/.ipython
    # database is neither read nor grown by a build
    second = nb.cells[1].outputs
    assert [(o.output_type, o.name, o.text) for o in second] == \
        [("stream", "stderr", ":memory:\n")]
    assert nb.metadata["language_info"]["name"] == "python"


def test_a_jupyter_kernel_manager_knows_the_project_kernel_as_ipykernel(kernel_name):
    assert HandshakeKernelManager(kernel_name=kernel_name).ipykernel is True
    assert AsyncKernelManager(kernel_name=kernel_name).ipykernel is False   # by name only
    assert HandshakeKernelManager(kernel_name=kernel_name).client_factory is \
        HandshakeKernelClient


async def _start(kernel_name, cwd):
    km = HandshakeKernelManager(kernel_name=kernel_name)
    await km.start_kernel(cwd=str(cwd))
    kc = km.client()
    kc.start_channels()
    return km, kc


async def _execute(kc, code):
    """Run ``code``; return every IOPub message up to its ``idle``, whatever its parent."""
    msg_id = kc.execute(code)
    seen = []
    while True:
        msg = await kc.get_iopub_msg(timeout=30)
        seen.append(msg)
        if (msg["msg_type"] == "status" and msg["content"]["execution_state"] == "idle"
                and msg["parent_header"].get("msg_id") == msg_id):
            return msg_id, seen


def test_iopub_connecting_late_is_retried_until_an_idle_of_the_handshake_arrives(
        kernel_name, tmp_path, monkeypatch):
    """The first two requests' IOPub messages are dropped, as when the kernel published
    them before this client's subscription reached it: the client asks again, and is ready
    only at a request whose reply *and* idle it holds."""
    asked, dropped = [], []
    kernel_info = HandshakeKernelClient.kernel_info

    def counting(self, *args, **kwargs):
        msg_id = kernel_info(self, *args, **kwargs)
        asked.append(msg_id)
        return msg_id

    monkeypatch.setattr(HandshakeKernelClient, "kernel_info", counting)

    async def run():
        km, kc = await _start(kernel_name, tmp_path)
        try:
            get = kc.iopub_channel.get_msg

            async def lossy(timeout=None):
                while True:
                    msg = await get(timeout)
                    if msg["parent_header"].get("msg_id") not in asked[:2]:
                        return msg
                    dropped.append(msg["msg_type"])

            kc.iopub_channel.get_msg = lossy
            await kc.wait_for_ready(timeout=60)
            kc.iopub_channel.get_msg = get
            return await _execute(kc, "x = 6 * 7\nprint(x)")
        finally:
            kc.stop_channels()
            await km.shutdown_kernel(now=True)

    msg_id, seen = asyncio.run(run())
    assert len(asked) >= 3 and "status" in dropped
    ours = [m for m in seen if m["parent_header"].get("msg_id") == msg_id]
    assert [m["content"]["text"] for m in ours if m["msg_type"] == "stream"] == ["42\n"]
    # whatever else arrived is the handshake's (its requests' busy/idle, the kernel's
    # welcome and start-up status): parented by a handshake request or by nothing
    others = {m["parent_header"].get("msg_id") for m in seen} - {msg_id}
    assert others <= set(asked) | {None}


@pytest.mark.parametrize("code, timeout, error", [
    ("raise SystemExit(3)", 60, "Kernel died before replying"),     # exits at once
    ("import time; time.sleep(60)", 1, "didn't respond in 1 seconds"),   # never answers
], ids=["dies while starting", "does not answer"])
def test_a_kernel_that_never_answers_is_reported(kernel_name, tmp_path, monkeypatch, code,
                                                 timeout, error):
    monkeypatch.setattr(kernelclient, "NO_REPLY_RETRY", 0.2)

    async def run():
        km = HandshakeKernelManager(kernel_name=kernel_name)
        km.kernel_spec.argv = [km.kernel_spec.argv[0], "-c", code]
        await km.start_kernel(cwd=str(tmp_path))
        kc = km.client()
        kc.start_channels()
        try:
            with pytest.raises(RuntimeError, match=error):
                await kc.wait_for_ready(timeout=timeout)
        finally:
            kc.stop_channels()
            await km.shutdown_kernel(now=True)

    asyncio.run(run())
