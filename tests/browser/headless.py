"""Headless Chromium for the browser tests, driven from its command line: what a page rendered.

Chromium is the first of chromium, chromium-browser, google-chrome on PATH, or ``$TIRELAKE_CHROMIUM``;
a test module without one is skipped, saying so (``needs_chromium``). ``--dump-dom`` gives what the
page's JavaScript app rendered, ``--screenshot`` a picture for a person; both are kept in
``reports/test-artifacts/browser/`` (ignored by git; or ``$TIRELAKE_TEST_ARTIFACTS/browser/``) for CI
to upload. Each Chromium runs in a fresh profile, in a session of its own, and whatever it leaves
running is stopped by pid.
"""

from __future__ import annotations

import contextlib
import html
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("TIRELAKE_TEST_ARTIFACTS") or REPO / "reports" / "test-artifacts") / "browser"
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> Path | None:
    """``$TIRELAKE_CHROMIUM`` if set, else the first of BROWSERS on PATH (Debian's is /usr/bin/chromium)."""
    named = os.environ.get("TIRELAKE_CHROMIUM")
    for candidate in [named] if named else BROWSERS:
        found = shutil.which(candidate)
        if found:
            return Path(found)
    return None


CHROMIUM = find_chromium()

needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason=(
        f"no Chromium binary found ({os.environ.get('TIRELAKE_CHROMIUM') or ', '.join(BROWSERS)}"
        " on PATH): install it (CI does: apt-get install -y chromium) or set TIRELAKE_CHROMIUM"
    ),
)

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--window-size=1920,1080",
]


def chromium(url: str, name: str, budget_ms: int = 30000) -> str:
    """Load ``url`` in a fresh headless Chromium; keep ``<name>.png`` and ``<name>.html``; return the text."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    png, dom = ARTIFACTS / f"{name}.png", ARTIFACTS / f"{name}.html"
    with tempfile.TemporaryDirectory(prefix="tirelake-chromium-") as profile:
        cmd = [
            str(CHROMIUM),
            *FLAGS,
            f"--user-data-dir={profile}",
            f"--virtual-time-budget={budget_ms}",  # the JavaScript app renders before the DOM is dumped
            f"--screenshot={png}",
            "--dump-dom",
            url,
        ]
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True
        )
        try:
            out, _ = proc.communicate(timeout=180)
        finally:
            reap(proc)
    dom.write_text(out, encoding="utf-8")
    text = re.sub(r"<(script|style)[^>]*>.*?</\1>", " ", out, flags=re.S)
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", " ", text)))


def reap(proc: subprocess.Popen) -> None:
    """A process (Chromium) and whatever it started (its helpers), by their pids, if anything is left."""
    try:
        family = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        family = []
    if proc.poll() is None:
        proc.kill()
    for child in family:
        with contextlib.suppress(psutil.NoSuchProcess):
            child.kill()
    proc.wait(timeout=30)


def dom(name: str) -> str:
    """The DOM the last ``chromium(..., name)`` dumped."""
    return (ARTIFACTS / f"{name}.html").read_text(encoding="utf-8")


def page(url: str, name: str, expect: list[str]) -> str:
    """The page's text once every expected string shows in its text or its DOM (two retries, each
    with more virtual time: the UI fetches its data after it has rendered, slowly on a busy machine)."""
    text = ""
    for attempt in range(3):
        text = chromium(url, name, budget_ms=30000 + 30000 * attempt)
        rendered = dom(name)
        if all(e in text or e in rendered for e in expect):
            break
    return text
