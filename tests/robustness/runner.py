"""A CLI runner for property-based robustness tests: every case in its own process, with a timeout.

Starting ``mocapclean`` costs about a second (importing pxr); a hypothesis run wants many cases.
The runner keeps one driver process that has imported the CLI and forks a child per case: the
child runs the command as the entry point does (its signal handlers, its exit code), so a crash,
an abort or a hang of one case is that child's alone, and each case starts in about 10 ms.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass

#: Examples per property; raise with MOCAPCLEAN_ROBUSTNESS_EXAMPLES for a longer search (a bench).
EXAMPLES = int(os.environ.get("MOCAPCLEAN_ROBUSTNESS_EXAMPLES", "16"))
#: Seconds a case may take before it counts as a hang.
CASE_TIMEOUT = 60.0
#: Exit codes the CLI documents (success, bad input, usage, quality warning, SIGINT, SIGTERM).
ALLOWED_CODES = {0, 1, 2, 3, 130, 143}

_DRIVER = r"""
import json, os, signal, sys, tempfile, time
import mocapclean.cli as cli
import pxr.Usd  # noqa: F401 - imported once here, not per case
for line in sys.stdin:
    request = json.loads(line)
    out, err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    pid = os.fork()
    if pid == 0:
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        sys.argv = ["mocapclean", *request["argv"]]
        code = 0
        try:
            cli.main()
        except SystemExit as exit:
            code = exit.code if isinstance(exit.code, int) else (0 if exit.code is None else 1)
        except BaseException:
            import traceback
            traceback.print_exc()
            code = 1
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    deadline = time.monotonic() + request["timeout"]
    status = None
    while status is None:
        done, raw = os.waitpid(pid, os.WNOHANG)
        if done:
            status = raw
        elif time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            status = "timeout"
        else:
            time.sleep(0.005)
    code = "timeout" if status == "timeout" else os.waitstatus_to_exitcode(status)
    texts = []
    for handle in (out, err):
        handle.seek(0)
        texts.append(handle.read().decode(errors="replace"))
        handle.close()
    print(json.dumps({"code": code, "stdout": texts[0], "stderr": texts[1]}), flush=True)
"""


@dataclass(frozen=True)
class CaseResult:
    """One CLI run: exit code (negative: killed by that signal; ``'timeout'``) and its output."""

    code: int | str
    stdout: str
    stderr: str


class CaseRunner:
    """Runs ``mocapclean ARGS`` cases in forked children of one driver process."""

    def __init__(self):
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self._driver = subprocess.Popen(
            [sys.executable, "-c", _DRIVER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
        )

    def run(self, *argv, timeout: float = CASE_TIMEOUT) -> CaseResult:
        self._driver.stdin.write(json.dumps({"argv": [str(a) for a in argv], "timeout": timeout}) + "\n")
        self._driver.stdin.flush()
        answer = json.loads(self._driver.stdout.readline())
        return CaseResult(answer["code"], answer["stdout"], answer["stderr"])

    def close(self):
        self._driver.stdin.close()
        self._driver.wait(timeout=30)


def assert_handled(result: CaseResult, what: str) -> None:
    """The case was cleaned or refused with one line: an allowed exit code, no traceback, no hang."""
    assert result.code != "timeout", f"{what}: no answer in {CASE_TIMEOUT:g} s"
    assert result.code in ALLOWED_CODES, f"{what}: exit code {result.code}\n{result.stderr}"
    assert "Traceback" not in result.stderr, f"{what}:\n{result.stderr}"
    if result.code in (1, 2):
        errors = [line for line in result.stderr.splitlines() if line.startswith(("mocapclean: error:", "Error:"))]
        assert len(errors) == 1, f"{what}: expected one error line\n{result.stderr}"
