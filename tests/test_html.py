"""The interactive HTML map: its content, the CLI export, the page in a real headless browser."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import matplotlib as mpl
import numpy as np
import pytest
from click.testing import CliRunner

from cliffmap.circular import TWO_PI
from cliffmap.cli.commands import cli
from cliffmap.map import CliffMap
from cliffmap.plot.layers import arrow_scale, mode_table

pytest.importorskip("plotly", reason="plotly not installed: pip install 'cliffmap[html]'")
from cliffmap.io.maps.html import DIV_ID, hover_texts, html_figure, write_html

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


@pytest.fixture
def small_map() -> CliffMap:
    """2 × 2 locations: two components, one, none, and two (one just below 2π)."""
    return CliffMap.from_components(
        x=[0.0, 1.0, 0.0, 1.0],
        y=[0.0, 0.0, 1.0, 1.0],
        weights=[[0.7, 0.3], [1.0], [], [0.45, 0.55]],
        means=[[[0.1, 1.0], [3.0, 0.5]], [[1.6, 1.2]], [], [[4.0, 0.8], [6.2, 1.1]]],
        covariances=[
            [np.diag([0.04, 0.01]), [[0.09, 0.012], [0.012, 0.04]]],
            [np.diag([0.02, 0.02])],
            [],
            [np.diag([0.1, 0.05]), np.diag([0.03, 0.06])],
        ],
        motion_probability=[0.3, 0.5, np.nan, 0.1],
        observation_ratio=[1.0, 1.0, 0.5, 1.0],
        n_observations=[10, 20, 0, 30],
        n_moving=[8, 15, 0, 25],
        attrs={"step": 1.0, "radius": 1.0},
    )


def component_lines(cliffmap: CliffMap, location: int) -> list[str]:
    """The hover line expected for each component of a location, by decreasing weight."""
    weights, means, covs = cliffmap.mixture(location)
    order = np.argsort(-weights, kind="stable")
    return [
        f"π = {weights[j]:.3f}, θ = {np.degrees(means[j, 0]):.1f}°, ρ = {means[j, 1]:.3f} m/s, "
        f"σθ = {np.degrees(np.sqrt(covs[j, 0, 0])):.1f}°, σρ = {np.sqrt(covs[j, 1, 1]):.3f} m/s"
        for j in order
    ]


# ---------------------------------------------------------------- the content
def test_hover_lists_p_q_n_and_every_component(small_map):
    texts = hover_texts(small_map)
    first = texts[0].split("<br>")
    assert first[:4] == [
        "location 0 at (0.00, 0.00) m",
        "p̄ = 0.300, q̄ = 1.000, trust = 1.00",
        "n = 10 observations, 8 moving",
        "2 components",
    ]
    expected = component_lines(small_map, 0)
    assert [line.split(": ", 1)[1].rsplit(", corr", 1)[0] for line in first[4:]] == expected
    assert first[5].endswith(f"corr = {0.012 / (0.3 * 0.2):.2f}")
    assert "p̄ = unknown" in texts[2]
    assert texts[2].endswith("no distribution")
    assert texts[3].split("<br>")[4].startswith("1: π = 0.550, θ = 355.2°")  # heavier first


def test_arrows_one_per_component_from_location_along_theta(small_map):
    figure = html_figure(small_map, min_weight=0.05)
    arrows = [trace for trace in figure.data if trace.mode == "lines"]
    modes = mode_table(small_map, 0.05)
    scale = arrow_scale(small_map, modes["speed"].to_numpy())
    tips = []
    for trace in arrows:
        xs = np.asarray(trace.x, dtype=float).reshape(
            -1, 7
        )  # start, tip, barb, gap, tip, barb, gap
        ys = np.asarray(trace.y, dtype=float).reshape(-1, 7)
        theta = np.arctan2(ys[:, 1] - ys[:, 0], xs[:, 1] - xs[:, 0]) % TWO_PI
        centre = float(trace.name.split("≈ ")[1].rstrip("°"))
        assert np.all(np.abs((np.degrees(theta) - centre + 180) % 360 - 180) <= 5.0 + 1e-9)
        tips += list(zip(xs[:, 0], ys[:, 0], xs[:, 1], ys[:, 1], strict=True))
    assert len(tips) == len(modes) == 5
    expected = {
        (x, y, x + scale * r * np.cos(t), y + scale * r * np.sin(t))
        for x, y, t, r in modes[["x", "y", "theta", "speed"]].itertuples(index=False)
    }
    assert np.allclose(sorted(tips), sorted(expected))
    # coloured as the matplotlib maps (cyclic hsv): both sides of θ = 0 are red
    colours = {trace.name: trace.line.color for trace in arrows}
    for name, colour in colours.items():
        centre = float(name.split("≈ ")[1].rstrip("°")) / 360
        assert colour == mpl.colors.to_hex(mpl.colormaps["hsv"](centre))
    for name in ("θ ≈ 5°", "θ ≈ 355°"):
        red, green, blue = (int(colours[name][k : k + 2], 16) for k in (1, 3, 5))
        assert red == 255
        assert max(green, blue) < 64
    assert len(html_figure(small_map, min_weight=0.5).data) == 3 + 2  # 3 arrows left, 2 more


def test_page_is_self_contained_and_written_atomically(small_map, tmp_path):
    path = write_html(small_map, tmp_path / "map.html")
    page = path.read_text(encoding="utf-8")
    assert "<script src=" not in page  # plotly.js is inlined: no network needed
    assert "Plotly.newPlot" in page
    assert f'id="{DIV_ID}"' in page
    assert len(page) > 1_000_000
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


@pytest.mark.slow
def test_cli_export_html(small_map, tmp_path, monkeypatch):
    map_path, out = small_map.save(tmp_path / "map.nc"), tmp_path / "map.html"
    runner = CliRunner()
    result = runner.invoke(cli, ["export", str(map_path), "--to", "html", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "location 3 at (1.00, 1.00) m" in out.read_text(encoding="utf-8")
    monkeypatch.setitem(sys.modules, "plotly.graph_objects", None)  # as if not installed
    missing = tmp_path / "missing.html"
    result = runner.invoke(cli, ["export", str(map_path), "--to", "html", "-o", str(missing)])
    assert result.exit_code == 2
    assert "pip install 'cliffmap[html]'" in result.output
    assert not missing.exists()


# ------------------------------------------------------------ in the browser
class HeadlessChromium:
    """Debian's chromium, headless, driven by DevTools protocol over ``--remote-debugging-pipe``.

    The browser reads NUL-terminated JSON commands on its fd 3 and answers on fd 4.
    It runs in its own session, so :meth:`close` can end it and all its children.
    """

    def __init__(self, executable: Path = CHROMIUM) -> None:
        self.profile = tempfile.TemporaryDirectory(prefix="cliffmap-chromium-")
        commands_in, self.commands = os.pipe()
        self.replies, replies_out = os.pipe()

        def pipes_on_3_and_4() -> None:  # in the child: dup first, so the two cannot clash
            read_end, write_end = os.dup(commands_in), os.dup(replies_out)
            os.dup2(read_end, 3)
            os.dup2(write_end, 4)

        self.process = subprocess.Popen(
            [
                str(executable),
                *CHROMIUM_FLAGS,
                f"--user-data-dir={self.profile.name}",
                "--remote-debugging-pipe",
                "--window-size=1000,800",
                "about:blank",
            ],
            preexec_fn=pipes_on_3_and_4,
            close_fds=False,
            start_new_session=True,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(commands_in)
        os.close(replies_out)
        self.buffer = b""
        self.last_id = 0
        self.session: str | None = None

    def send(self, method: str, timeout: float = 30.0, **params: object) -> dict:
        """Send one command (to the attached page, if any) and return its result."""
        self.last_id += 1
        message = {"id": self.last_id, "method": method, "params": params}
        if self.session and not method.startswith(("Target.", "Browser.")):
            message["sessionId"] = self.session
        os.write(self.commands, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" not in self.buffer:
                left = max(0.0, deadline - time.monotonic())
                ready, _, _ = select.select([self.replies], [], [], left)
                if not ready:
                    raise TimeoutError(f"chromium did not answer {method} in {timeout} s")
                chunk = os.read(self.replies, 1 << 16)
                if not chunk:
                    raise RuntimeError("chromium closed the pipe")
                self.buffer += chunk
            raw, self.buffer = self.buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self.last_id:  # events and other replies are skipped
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def open(self, url: str) -> None:
        target = self.send("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.send("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        self.send("Page.navigate", url=url)
        # Page.navigate answers before the new document exists: wait for it to have loaded,
        # else the first evaluate can run in about:blank or in a context being torn down
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            try:
                if self.evaluate(f"location.href === {json.dumps(url)} && "
                                 "document.readyState === 'complete'"):  # fmt: skip
                    return
            except RuntimeError:  # "Execution context was destroyed" while navigating
                pass
            time.sleep(0.05)
        raise TimeoutError(f"chromium did not load {url} in 30 s")

    def evaluate(self, expression: str) -> object:
        """The value of a JavaScript expression in the page (promises awaited)."""
        result = self.send(
            "Runtime.evaluate", expression=expression, awaitPromise=True, returnByValue=True
        )
        if "exceptionDetails" in result:
            raise RuntimeError(result["exceptionDetails"])
        return result["result"].get("value")

    def close(self) -> None:
        try:
            self.send("Browser.close", timeout=5)
            self.process.wait(10)
        except (OSError, RuntimeError, TimeoutError, subprocess.TimeoutExpired):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGKILL)  # the browser and its children
            self.process.wait()
        finally:
            os.close(self.commands)
            os.close(self.replies)
            self.profile.cleanup()


@pytest.fixture
def browser():
    if not CHROMIUM.exists():
        pytest.skip(
            f"chromium not installed ({CHROMIUM} missing): as root, "
            "apt-get update && apt-get install -y chromium (.ci/run does this)"
        )
    chromium = HeadlessChromium()
    yield chromium
    chromium.close()


WAIT_FOR_PLOT = f"""new Promise((done, fail) => {{
  const start = Date.now();
  (function poll() {{
    const plot = document.getElementById("{DIV_ID}");
    if (plot && plot._fullLayout && plot.querySelector(".scatterlayer .trace")) done(true);
    else if (Date.now() - start > 20000) fail("no plot after 20 s");
    else setTimeout(poll, 50);
  }})();
}})"""

ARROW_STROKES = f"""Array.from(document.querySelectorAll("#{DIV_ID} .scatterlayer .trace"))
  .map((trace, i) => [document.getElementById("{DIV_ID}").data[i].name,
                      Array.from(trace.querySelectorAll("path.js-line"))
                        .map(path => (path.getAttribute("d") || "").split("M").length - 1)
                        .reduce((a, b) => a + b, 0)])"""


def _pixel(x: float, y: float) -> str:
    return f"""(() => {{ const layout = document.getElementById("{DIV_ID}")._fullLayout;
  return [layout.xaxis._offset + layout.xaxis.l2p({x}),
          layout.yaxis._offset + layout.yaxis.l2p({y})]; }})()"""


def _hover_labels(prefix: str) -> str:
    """The hover labels shown, once one alone starts with ``prefix`` (the last may linger).

    Polled for up to 10 s, so a loaded machine is waited for; then whatever is shown.
    """
    return f"""new Promise(done => {{
  const start = Date.now();
  (function poll() {{
    const labels = Array.from(document.querySelectorAll("#{DIV_ID} .hoverlayer .hovertext"))
      .map(e => e.textContent);
    const shown = labels.length === 1 && labels[0].startsWith({json.dumps(prefix)});
    if (shown || Date.now() - start > 10000)
      done(labels);
    else setTimeout(poll, 50);
  }})();
}})"""


@pytest.mark.slow
def test_browser_renders_arrows_and_hover_shows_the_components(small_map, tmp_path, browser):
    page = write_html(small_map, tmp_path / "map.html")
    browser.open(page.resolve().as_uri())
    assert browser.evaluate(WAIT_FOR_PLOT) is True
    strokes = dict(browser.evaluate(ARROW_STROKES))
    arrows = {name: n for name, n in strokes.items() if name.startswith("θ")}
    assert sum(arrows.values()) == 2 * len(mode_table(small_map, 0.05))  # shaft+barb, barb
    assert all(n > 0 for n in arrows.values())
    for location in (3, 0):
        x, y = float(small_map.x[location]), float(small_map.y[location])
        px, py = browser.evaluate(_pixel(x, y))
        browser.send("Input.dispatchMouseEvent", type="mouseMoved", x=px, y=py)
        heading = f"location {location} at ({x:.2f}, {y:.2f}) m"
        labels = browser.evaluate(_hover_labels(heading))
        assert len(labels) == 1, labels
        label = labels[0]
        assert label.startswith(heading), label
        for line in component_lines(small_map, location):
            assert line in label, (line, label)
        other = 0 if location == 3 else 3
        assert not any(line in label for line in component_lines(small_map, other))


@pytest.mark.slow
def test_browser_answers_late_with_a_timeout_error(small_map, tmp_path, browser):
    """A command not answered in time is a TimeoutError (not a ValueError from select)."""
    browser.open(write_html(small_map, tmp_path / "map.html").resolve().as_uri())
    slow = "new Promise(done => setTimeout(() => done(1), 1500))"
    with pytest.raises(TimeoutError, match=r"did not answer Runtime\.evaluate"):
        browser.send("Runtime.evaluate", timeout=0, expression=slow, awaitPromise=True)
    assert browser.evaluate("2 + 2") == 4  # the late answer is skipped
