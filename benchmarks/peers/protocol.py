"""A peer renderer in a subprocess, answering one JSON request per line.

The subprocess (a peer's worker module, run by the Python that has the peer installed)
reads requests from stdin and writes each answer on one stdout line that starts with
REPLY_MARK: whatever else the peer prints (Blender's progress, Dr.Jit's warnings) is
ignored. A crash, a hang past the request's timeout or a reply that is an error becomes a
PeerError with the tail of the peer's stderr, and the benchmark goes on without that peer:
a crashing JIT or Blender must not take it down. Keeping the process across requests lets
the benchmark warm a peer once and interleave its timed renders with ours.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import subprocess
import sys
import threading
import traceback

REPLY_MARK = "@@peer-reply "


class PeerError(RuntimeError):
    pass


class PeerProcess:
    def __init__(self, name: str, python: str, script: str, env: dict | None = None,
                 start_timeout: float = 120.0):
        self.name = name
        self._stderr = collections.deque(maxlen=40)
        self._replies: queue.Queue = queue.Queue()
        self.proc = subprocess.Popen([python, "-u", script, "--serve"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env, bufsize=1)
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()
        self.info = self.call({"op": "hello"}, timeout=start_timeout)

    def _read_stdout(self):
        for line in self.proc.stdout:
            if line.startswith(REPLY_MARK):
                self._replies.put(line[len(REPLY_MARK):])
        self._replies.put(None)   # end of stream: the process is gone

    def _read_stderr(self):
        for line in self.proc.stderr:
            self._stderr.append(line.rstrip())

    def stderr_tail(self, lines: int = 8) -> str:
        return " | ".join(list(self._stderr)[-lines:])

    # Seconds a request may take before the peer is taken for hung (and killed).
    request_timeout = 600.0

    def call(self, request: dict, timeout: float | None = None) -> dict:
        timeout = self.request_timeout if timeout is None else timeout
        if self.proc.poll() is not None:
            raise PeerError(f"{self.name}: the process has exited ({self.proc.returncode})")
        try:
            self.proc.stdin.write(json.dumps(request) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            raise PeerError(f"{self.name}: cannot send a request ({e}); {self.stderr_tail()}")
        try:
            line = self._replies.get(timeout=timeout)
        except queue.Empty:
            self.close(kill=True)
            raise PeerError(f"{self.name}: no answer to {request['op']} in {timeout:.0f} s")
        if line is None:
            self.proc.wait(timeout=10)
            raise PeerError(f"{self.name}: the process died during {request['op']} "
                            f"(exit {self.proc.returncode}); {self.stderr_tail()}")
        reply = json.loads(line)
        if "error" in reply:
            raise PeerError(f"{self.name}: {request['op']} failed: {reply['error']}")
        return reply

    def close(self, kill: bool = False) -> None:
        if self.proc.poll() is None:
            if not kill:
                try:
                    self.proc.stdin.close()
                    self.proc.wait(timeout=20)
                    return
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self.proc.kill()
            self.proc.wait()


def serve(handlers: dict) -> None:
    """The worker's loop: one request per stdin line to handlers[request['op']](request),
    one reply per line; an exception becomes an error reply, the loop goes on."""
    out = sys.stdout
    # Peers print to stdout too (Blender does): replies go through a duplicate of the
    # original stdout, and stdout itself is pointed at stderr so nothing else lands there.
    reply_stream = os.fdopen(os.dup(out.fileno()), "w", buffering=1)
    os.dup2(sys.stderr.fileno(), out.fileno())
    for line in sys.stdin:
        if not line.strip():
            continue
        request = json.loads(line)
        try:
            reply = handlers[request["op"]](request)
        except Exception as e:   # reported to the host, which decides what to skip
            traceback.print_exc(file=sys.stderr)
            reply = {"error": f"{type(e).__name__}: {e}"}
        reply_stream.write(REPLY_MARK + json.dumps(reply) + "\n")
        reply_stream.flush()
