"""The command line: every command, its help, and user errors (exit 2, no output)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from cliffmap.cli.commands import cli
from cliffmap.io.maps.netcdf import load, write_netcdf
from flows import two_flows_csv

COMMANDS = ["build", "info", "plot", "export", "demo", "impute", "stability", "evaluate", "predict"]


@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def csv_input(tmp_path):
    """Two crossing flows as a generic CSV with velocity components."""
    return two_flows_csv(tmp_path / "flows.csv")


def _build(runner, csv_input, out, *extra):
    args = [
        "build",
        str(csv_input),
        "--format",
        "csv",
        "--option",
        "vx=vx",
        "--option",
        "vy=vy",
        "--step",
        "1",
        "--radius",
        "1",
        "-q",
        "-o",
        str(out),
        *extra,
    ]
    return runner.invoke(cli, args)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(runner, command):
    result = runner.invoke(cli, [command, "--help"])
    assert result.exit_code == 0
    assert "Usage:" in result.output


def test_python_dash_m_runs_the_cli():
    result = subprocess.run(
        [sys.executable, "-m", "cliffmap", "--help"], capture_output=True, text=True
    )
    assert result.returncode == 0
    assert all(c in result.stdout for c in COMMANDS)


@pytest.mark.slow
def test_build_info_plot_export(runner, csv_input, tmp_path):
    out = tmp_path / "map.nc"
    result = _build(runner, csv_input, out)
    assert result.exit_code == 0, result.output
    m = load(out)
    assert m.grid_shape == (4, 5)
    weights, means, _ = m.mixture(int(np.argmax(m.dataset["n_moving"].to_numpy())))
    np.testing.assert_allclose(
        np.sort(means[weights > 0.2, 0]), [np.pi / 4, 3 * np.pi / 4], atol=0.1
    )

    info = runner.invoke(cli, ["info", str(out), "--json"])
    assert info.exit_code == 0
    facts = json.loads(info.output)
    assert facts["locations"] == 20
    assert facts["fitted_locations"] == 20
    assert facts["grid"] == "5 x 4"
    text = runner.invoke(cli, ["info", str(out)])
    assert "fitted locations: 20" in text.output

    data = ["--data", str(csv_input)]  # read as the map recorded: csv with vx, vy
    for layer, extra in (("modes", []), ("motion", []), ("observations", data), ("location", [])):
        png = tmp_path / f"{layer}.png"
        result = runner.invoke(
            cli, ["plot", str(out), "-o", str(png), "--layer", layer, "--dpi", "40", *extra]
        )
        assert result.exit_code == 0, result.output
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a map never makes cliffmap read a file: its source is a name, not a path to follow
    assert load(out).dataset.attrs["source"] == csv_input.name
    result = runner.invoke(cli, ["plot", str(out), "-o", str(png), "--layer", "observations"])
    _one_line_error(result, "--data")

    dense = tmp_path / "dense.nc"
    result = runner.invoke(
        cli,
        [
            "impute",
            str(out),
            "--spacing",
            "2",
            "--step",
            "1",
            "--kernel",
            "1",
            "--virtual-samples",
            "100",
            "-q",
            "-o",
            str(dense),
        ],
    )
    assert result.exit_code == 0, result.output
    imputed = load(dense)
    assert imputed.grid_shape == (4, 5)  # the extent of the map the sparse one came from
    assert (imputed.dataset["trust"] < 1).any()
    trust = tmp_path / "trust.png"
    result = runner.invoke(cli, ["plot", str(dense), "--layer", "trust", "-o", str(trust)])
    assert result.exit_code == 0, result.output

    for target in ("xml", "csv"):
        dest = tmp_path / f"map.{target}"
        result = runner.invoke(cli, ["export", str(out), "--to", target, "-o", str(dest)])
        assert result.exit_code == 0, result.output
        assert dest.stat().st_size > 0


def _one_line_error(result, *fragments):
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("cliffmap: error:"), result.output
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0]


def test_bad_rows_give_one_line_exit_2_and_no_output(runner, csv_input, tmp_path):
    lines = csv_input.read_text().splitlines()
    lines[7] = "1.0,2.0,nan,0.5,0.5"
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "never.nc"
    result = _build(runner, bad, out)
    _one_line_error(result, "bad.csv", "row 8", "column y")
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.slow
def test_a_failed_build_keeps_the_previous_map(runner, csv_input, tmp_path):
    out = tmp_path / "map.nc"
    assert _build(runner, csv_input, out).exit_code == 0
    before = out.read_bytes()
    result = _build(runner, csv_input, out, "--bounds", "100,110,100,110")
    _one_line_error(result, "radius")
    assert out.read_bytes() == before


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["build", "missing.csv", "-o", "x.nc"], "missing.csv"),
        (["info", "missing.nc"], "missing.nc"),
        (
            [
                "build",
                "{csv}",
                "--format",
                "csv",
                "--option",
                "vx=vx",
                "--option",
                "vy=vy",
                "--bounds",
                "1,2",
                "-o",
                "{tmp}/x.nc",
            ],
            "--bounds",
        ),
        (
            ["build", "{csv}", "--format", "csv", "--option", "nonsense=1", "-o", "{tmp}/x.nc"],
            "nonsense",
        ),
        (["build", "{csv}", "--format", "csv", "-o", "{tmp}/no/such/dir/x.nc"], "directory"),
    ],
)
def test_user_errors(runner, csv_input, tmp_path, monkeypatch, args, fragment):
    monkeypatch.chdir(tmp_path)
    args = [a.format(csv=csv_input, tmp=tmp_path) for a in args]
    _one_line_error(runner.invoke(cli, args), fragment)


def test_empty_file(runner, tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    result = runner.invoke(
        cli, ["build", str(empty), "--format", "csv", "-o", str(tmp_path / "m.nc")]
    )
    _one_line_error(result, "empty.csv")


def test_info_on_a_corrupt_map(runner, tmp_path):
    bad = tmp_path / "bad.nc"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    _one_line_error(runner.invoke(cli, ["info", str(bad)]), "bad.nc")


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--jobs", "0"], "jobs"),
        (["--jobs", "-3"], "--jobs"),
        (["--min-observations", "-5"], "--min-observations"),
        (["--frame-rate", "0"], "--frame-rate"),
        (["--radius", "inf"], "radius"),
        (["--step", "1e-7"], "grid"),
        (["--bounds", "0,inf,0,1"], "bounds"),
    ],
)
def test_bad_build_options(runner, csv_input, tmp_path, extra, fragment):
    out = tmp_path / "m.nc"
    _one_line_error(_build(runner, csv_input, out, *extra), fragment)
    assert not out.exists()


def test_outputs_that_are_not_regular_files_are_refused(runner, csv_input, tmp_path):
    fifo = tmp_path / "pipe.nc"
    os.mkfifo(fifo)
    _one_line_error(_build(runner, csv_input, fifo), "not a regular file")
    assert fifo.is_fifo()


def test_plot_refuses_unknown_figure_types_and_bad_dpi(runner, csv_input, tmp_path):
    out = tmp_path / "map.nc"
    assert _build(runner, csv_input, out).exit_code == 0
    _one_line_error(runner.invoke(cli, ["plot", str(out), "-o", str(tmp_path / "f.xyz")]), "xyz")
    result = runner.invoke(cli, ["plot", str(out), "-o", str(tmp_path / "f.png"), "--dpi", "0"])
    _one_line_error(result, "--dpi")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("damage", "fragment"),
    [
        (lambda ds: ds.attrs.update(format_version="abc"), "format_version"),
        (lambda ds: ds.attrs.update(grid_nx=7), "grid"),
        (lambda ds: ds.__setitem__("n_components", ds["n_components"] * 0 - 1), "n_components"),
        (lambda ds: ds.__delitem__("motion_probability"), "motion_probability"),
    ],
)
def test_damaged_maps_are_refused(runner, csv_input, tmp_path, damage, fragment):
    out = tmp_path / "map.nc"
    assert _build(runner, csv_input, out).exit_code == 0
    flow_map = load(out)
    damage(flow_map.dataset)
    write_netcdf(flow_map.dataset, tmp_path / "damaged.nc")  # save() would refuse it
    for command in (["info"], ["export", "--to", "xml", "-o", str(tmp_path / "x.xml")]):
        result = runner.invoke(cli, [command[0], str(tmp_path / "damaged.nc"), *command[1:]])
        _one_line_error(result, fragment)


def test_no_arguments_prints_help(runner):
    result = runner.invoke(cli, [])
    assert result.exit_code == 0
    assert "Usage:" in result.output


@pytest.mark.slow
def test_info_into_a_closed_pipe_is_quiet(runner, csv_input, tmp_path):
    """`cliffmap info map.nc | head`: the reader stops; no "Broken pipe" error."""
    out = tmp_path / "m.nc"
    assert _build(runner, csv_input, out).exit_code == 0
    process = subprocess.Popen(
        [sys.executable, "-m", "cliffmap", "info", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    process.stdout.close()  # before the command writes anything
    _, err = process.communicate(timeout=60)
    assert process.returncode == 141
    assert err == b""


@pytest.mark.slow
def test_location_plot_of_an_empty_location_names_a_fitted_one(runner, csv_input, tmp_path):
    out = tmp_path / "m.nc"
    assert _build(runner, csv_input, out, "--bounds", "0,8,0,3").exit_code == 0
    m = load(out)
    empty = int(np.flatnonzero(m.dataset["n_components"].to_numpy() == 0)[0])
    png = tmp_path / "l.png"
    result = runner.invoke(cli, ["plot", str(out), "--layer", "location", "--location", str(empty),
                                 "-o", str(png)])  # fmt: skip
    _one_line_error(result, f"location {empty}", "no fitted distribution", "nearest")
    assert not png.exists()
    fitted = int(np.flatnonzero(m.dataset["n_components"].to_numpy() > 0)[0])
    at = f"{m.x[fitted]},{m.y[fitted]}"
    result = runner.invoke(
        cli, ["plot", str(out), "--layer", "location", "--at", at, "-o", str(png)]
    )
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_dask_without_the_extra_is_one_line(runner, csv_input, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    out = tmp_path / "m.nc"
    _one_line_error(_build(runner, csv_input, out, "--dask"), "pip install 'cliffmap[dask]'")
    assert not out.exists()


def test_info_prints_short_numbers_and_says_what_it_counts(runner, csv_input, tmp_path):
    out = tmp_path / "m.nc"
    assert _build(runner, csv_input, out, "--radius", "0.4").exit_code == 0
    text = runner.invoke(cli, ["info", str(out)]).output
    assert "radius m: 0.4\n" in text
    assert "observations at locations: " in text  # pairs, not input velocities
    numbers = re.findall(r"(?<![\w/.])-?\d+\.\d+(?:e-?\d+)?", text)
    assert numbers
    assert all(len(v.replace(".", "").lstrip("-0")) <= 6 for v in numbers), numbers


def test_info_of_a_csv_map_leaves_out_the_counts_it_does_not_have(runner, csv_input, tmp_path):
    """A CLiFF-LHMP CSV has no counts (read as -1): no "observations at locations: 0"."""
    out = tmp_path / "m.nc"
    assert _build(runner, csv_input, out).exit_code == 0
    built = runner.invoke(cli, ["info", str(out)]).output
    assert re.search(r"^observations at locations: [1-9]\d*$", built, re.M), built
    foreign = tmp_path / "m.csv"
    exported = runner.invoke(cli, ["export", str(out), "--to", "csv", "-o", str(foreign)])
    assert exported.exit_code == 0, exported.output
    text = runner.invoke(cli, ["info", str(foreign)])
    assert text.exit_code == 0, text.output
    assert "fitted locations: 20" in text.output
    assert "observations at locations" not in text.output
    facts = json.loads(runner.invoke(cli, ["info", "--json", str(foreign)]).output)
    assert facts["observations_at_locations"] is None


def test_import_and_help_load_neither_numba_nor_xarray():
    """`import cliffmap` and `cliffmap --help` are light (PEP 562 lazy names): no pandas either."""
    code = (
        "import sys, cliffmap; from click.testing import CliRunner; "
        "from cliffmap.cli import cli; assert CliRunner().invoke(cli, ['--help']).exit_code == 0; "
        "print(sorted(m for m in ('numba', 'xarray', 'sklearn', 'pandas') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
@pytest.mark.parametrize(
    "module",
    ["cliffmap.io.ingest", "cliffmap.io.store", "cliffmap.build.tiles", "cliffmap.use.online",
     "cliffmap.evaluate.protocol", "cliffmap.map", "cliffmap.fit"],
)  # fmt: skip
def test_each_module_imports_first_in_a_fresh_interpreter(module):
    """No import cycle hides behind the package's lazy names (`cliffmap ingest` once hit one)."""
    subprocess.run([sys.executable, "-c", f"import {module}"], check=True, capture_output=True)


@pytest.mark.slow
def test_kernels_are_looked_for_where_numba_caches_them(tmp_path):
    """An empty NUMBA_CACHE_DIR is a first build, whatever is cached beside the sources.

    Issue 12 point 4: the check looked only beside the sources, so with the cache elsewhere
    (NUMBA_CACHE_DIR, or a user folder when the install is read-only) the first build
    compiled for a minute under a progress bar at 0 %, with no message.
    """
    code = "from cliffmap.build import driver; print(driver._kernels_cached())"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.strip() == "False"


@pytest.mark.slow
def test_a_first_build_with_an_empty_cache_compiles_in_two_processes(csv_input, tmp_path):
    """Cold: the helper process and this one fill one cache, and the build uses it."""
    cache = tmp_path / "numba-cache"
    args = ["build", str(csv_input), "--format", "csv", "--option", "vx=vx", "--option", "vy=vy",
            "--step", "1", "--radius", "1", "-o", str(tmp_path / "m.nc")]  # fmt: skip
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    done = subprocess.run([sys.executable, "-m", "cliffmap", *args], capture_output=True,
                          text=True, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "compiling the fitting kernels" in done.stderr
    cached = {p.name.split("-")[0] for p in cache.rglob("*.nbi")}
    assert {"merge_kernel.merge_segments", "em_kernel.em_segments"} <= cached
    again = subprocess.run([sys.executable, "-m", "cliffmap", *args], capture_output=True,
                           text=True, env=env)  # fmt: skip
    assert again.returncode == 0 and "compiling" not in again.stderr, again.stderr


def test_a_first_build_says_it_is_compiling(runner, csv_input, tmp_path, monkeypatch):
    """A fresh install compiles the kernels in the first fit: the user is told, not left waiting."""
    from cliffmap.build import driver

    monkeypatch.setattr(driver, "_kernels_cached", lambda: False)
    compiled = []
    warm_up = driver._compile
    monkeypatch.setattr(driver, "_compile", lambda params: compiled.append(warm_up(params)))
    args = ["build", str(csv_input), "--format", "csv", "--option", "vx=vx", "--option", "vy=vy",
            "--step", "1", "--radius", "1", "-o", str(tmp_path / "m.nc")]  # fmt: skip
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert "compiling the fitting kernels" in result.output
    # compiled before the bar starts, so that its rate and time left are the fit's
    assert len(compiled) == 1
    assert result.output.index("compiling") < result.output.index("fitting")
    quiet = runner.invoke(cli, [*args, "-q"])
    assert "compiling" not in quiet.output
    assert len(compiled) == 2


def test_a_first_tiled_build_says_it_is_compiling(runner, csv_input, tmp_path, monkeypatch):
    """Tile by tile (a store, --tile, -j, --dask) too: said and compiled before the tiles' bar.

    Issue 12 point 4: a first `cliffmap build atc.store` sat at "tiles: 0/4823" for 25 s
    with no word (the first tile compiled under the bar), then showed 1:34 left.
    """
    from cliffmap.build import driver

    cached = iter([False])  # not cached until the first compile
    monkeypatch.setattr(driver, "_kernels_cached", lambda: next(cached, True))
    compiled = []
    warm_up = driver._compile
    monkeypatch.setattr(driver, "_compile", lambda params: compiled.append(warm_up(params)))
    args = ["build", str(csv_input), "--format", "csv", "--option", "vx=vx", "--option", "vy=vy",
            "--step", "1", "--radius", "1", "--tile", "2",
            "-o", str(tmp_path / "m.nc")]  # fmt: skip
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert len(compiled) == 1
    assert "compiling the fitting kernels" in result.output
    assert result.output.index("compiling") < result.output.index("tiles")


@pytest.mark.parametrize(
    "args",
    [["info", "nothere.nc"], ["plot", "nothere.nc", "-o", "x.png"], ["export", "nothere.nc",
     "--to", "xml", "-o", "x.xml"], ["impute", "nothere.nc", "-o", "d.nc"]],
)  # fmt: skip
def test_a_missing_map_file_is_a_quick_one_line_error(args, tmp_path):
    """Checked before any heavy import: well under half a second on a quiet machine."""
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "cliffmap", *args], capture_output=True, text=True, cwd=tmp_path
    )
    assert done.returncode == 2
    assert done.stderr.strip().endswith("nothere.nc: no such map file")
    assert len(done.stderr.strip().splitlines()) == 1
    assert time.perf_counter() - started < 3.0  # generous: a shared CI machine


READ = ("--format", "csv", "--option", "vx=vx", "--option", "vy=vy", "--step", "1", "--radius", "1")


@pytest.mark.slow
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(tmp_path):
    """`-o` naming the input file (#13.6): a one-line error, the file untouched."""
    data = two_flows_csv(tmp_path / "obs.csv")
    before = data.read_bytes()
    result = subprocess.run(
        [sys.executable, "-m", "cliffmap", "build", str(data), *READ, "-q", "-o", str(data)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode != 0
    assert "the output is an input file" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert data.read_bytes() == before
    built = tmp_path / "m.nc"
    subprocess.run(
        [sys.executable, "-m", "cliffmap", "build", str(data), *READ, "-q", "-o", str(built)],
        check=True,
    )
    kept = built.read_bytes()
    result = subprocess.run(
        [sys.executable, "-m", "cliffmap", "export", str(built), "--to", "xml", "-o", str(built)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode != 0
    assert "the output is an input file" in result.stderr
    assert built.read_bytes() == kept


@pytest.mark.slow
def test_jobs_above_the_cpu_count_are_capped_with_a_note(tmp_path):
    """Issue 13 point 7: `--jobs 999` starts no more processes than there are CPUs."""
    data = two_flows_csv(tmp_path / "obs.csv")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "cliffmap",
            "build",
            str(data),
            *READ,
            "-q",
            "-j",
            "999",
            "-o",
            str(tmp_path / "m.nc"),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert f"--jobs 999 is more than the {os.cpu_count()} CPUs here" in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("step", ["0", "inf", "nan"])
def test_an_impossible_step_is_one_line_without_warnings(tmp_path, step):
    """Issue 13 point 8: `--step 0` printed numpy warnings before the error."""
    data = two_flows_csv(tmp_path / "obs.csv")
    args = [sys.executable, "-m", "cliffmap", "build", str(data), *READ[:6], "--step", step]
    result = subprocess.run(
        [*args, "-q", "-o", str(tmp_path / "m.nc")], capture_output=True, text=True, check=False
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"cliffmap: error: column step: step must be positive and finite, got {float(step)}"
    ]


@pytest.mark.slow
@pytest.mark.parametrize("source", ["/dev/zero", "secret"])
def test_no_command_reads_the_file_a_map_names_as_its_source(runner, csv_input, tmp_path, source):
    """Issue 13 point 3: a map's ``source`` is informational; no command opens it."""
    secret = tmp_path / "secret.txt"
    secret.write_text("PRIVATE-LINE-7f3a\n")
    out = tmp_path / "map.nc"
    assert _build(runner, csv_input, out).exit_code == 0
    flow_map = load(out)
    flow_map.dataset.attrs["source"] = str(secret) if source == "secret" else source
    crafted = flow_map.save(tmp_path / "crafted.nc")
    commands = [
        ["info", str(crafted)],
        ["export", str(crafted), "--to", "xml", "-o", str(tmp_path / "m.xml")],
        ["export", str(crafted), "--to", "csv", "-o", str(tmp_path / "m.csv")],
        ["plot", str(crafted), "--layer", "modes", "-o", str(tmp_path / "m.png")],
        ["impute", str(crafted), "--spacing", "2", "-q", "-o", str(tmp_path / "d.nc")],
    ]
    for command in commands:
        result = subprocess.run(
            [sys.executable, "-m", "cliffmap", *command],
            capture_output=True,
            text=True,
            check=False,
            timeout=120,  # reading /dev/zero would not end
        )
        assert "PRIVATE-LINE" not in result.stdout + result.stderr, command
        assert "Traceback" not in result.stderr, (command, result.stderr)
        assert result.returncode == 0, (command, result.stderr)


@pytest.mark.slow
def test_info_plot_and_export_read_the_csv_and_xml_maps_predict_reads(runner, csv_input, tmp_path):
    """Issue 12 point 8: the other tools' map files are maps to every command."""
    out = tmp_path / "map.nc"
    assert _build(runner, csv_input, out).exit_code == 0
    for target in ("csv", "xml"):
        foreign = tmp_path / f"map.{target}"
        assert (
            runner.invoke(cli, ["export", str(out), "--to", target, "-o", str(foreign)]).exit_code
            == 0
        )
        info = runner.invoke(cli, ["info", str(foreign)])
        assert info.exit_code == 0, info.output
        assert "fitted locations:" in info.output
        assert "observation ratio range: [nan" not in info.output  # unknown q̄ is not shown
        figure = tmp_path / f"{target}.png"
        drawn = runner.invoke(cli, ["plot", str(foreign), "--layer", "modes", "-o", str(figure)])
        assert drawn.exit_code == 0, drawn.output
        assert figure.stat().st_size > 0
        other = "xml" if target == "csv" else "csv"
        again = tmp_path / f"again.{other}"
        moved = runner.invoke(cli, ["export", str(foreign), "--to", other, "-o", str(again)])
        assert moved.exit_code == 0, moved.output
        assert again.stat().st_size > 0


def test_the_console_script_freezes_the_heap_on_its_way_out(monkeypatch):
    """Its exit skips the collector's last walk over every imported module (cli.commands.main)."""
    import gc

    from cliffmap.cli import commands

    frozen = []
    monkeypatch.setattr(gc, "freeze", lambda: frozen.append(True))
    monkeypatch.setattr(sys, "argv", ["cliffmap", "--version"])
    commands.main()
    assert frozen == [True]
    monkeypatch.setattr(sys, "argv", ["cliffmap", "no-such-command"])
    with pytest.raises(SystemExit) as exited:
        commands.main()
    assert exited.value.code == 2
    assert frozen == [True, True]  # on failure too
