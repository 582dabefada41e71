"""Occupancy grids: ROS map_server files, exact line of sight, walls in build, impute and plot."""

from __future__ import annotations

import matplotlib as mpl

mpl.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
import xarray as xr
import yaml
from click.testing import CliRunner
from PIL import Image

from cliffmap.build.driver import build_map
from cliffmap.circular import angle_difference
from cliffmap.cli.commands import cli
from cliffmap.errors import InputError
from cliffmap.io.maps.netcdf import load
from cliffmap.map import CliffMap
from cliffmap.observations import validate
from cliffmap.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid, mask_occupied
from cliffmap.plot.layers import plot_modes, plot_occupancy
from cliffmap.swgmm import undirected
from cliffmap.use import impute as impute_module
from cliffmap.use.impute import impute, sparse_map, trust_nw

TWO_PI = 2 * np.pi

# the wall of the flow tests: image column 15 spans x in [0.95, 1.05), all rows
RESOLUTION, ORIGIN, WALL_COLUMN = 0.1, (-0.55, -0.55), 15
UP, DOWN = np.pi / 2, 3 * np.pi / 2


def _write_map(folder, pixels, name="map.pgm", **keys):
    """A ROS map_server map: an image and its YAML; returns the YAML path."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(folder / name)
    meta = {"image": name, "resolution": 0.5, "origin": [1.0, 2.0, 0.0], **keys}
    path = folder / "map.yaml"
    path.write_text(yaml.safe_dump(meta))
    return path


def _walled(rows=50, cols=32):
    """White (free) map, image column WALL_COLUMN black (a one-cell wall)."""
    pixels = np.full((rows, cols), 254, dtype=np.uint8)
    pixels[:, WALL_COLUMN] = 0
    return pixels


def _wall_grid():
    cells = np.zeros((50, 32), dtype=np.int8)
    cells[:, WALL_COLUMN] = OCCUPIED
    return OccupancyGrid.from_array(cells, RESOLUTION, ORIGIN)


# ------------------------------------------------------------------ the file


def test_trinary_map_row_zero_is_the_top(tmp_path):
    pixels = np.full((4, 5), 254)  # 5 x 4 cells of 0.5 m from (1, 2): x in [1, 3.5), y in [2, 4)
    pixels[0, 0] = 0  # top-left: black, occupied
    pixels[3, 4] = 205  # bottom-right: ROS's grey, unknown
    grid = OccupancyGrid.from_yaml(_write_map(tmp_path, pixels))
    assert grid.resolution == 0.5
    assert grid.origin == (1.0, 2.0, 0.0)
    assert grid.source == str((tmp_path / "map.yaml").resolve())
    assert grid.occupied(1.1, 3.9)  # top-left cell holds y max
    assert not grid.occupied(1.1, 2.1)
    states = grid.state([1.1, 1.1, 3.4, 0.0, 1.1], [3.9, 2.1, 2.1, 2.5, 4.5])
    np.testing.assert_array_equal(states, [OCCUPIED, FREE, UNKNOWN, UNKNOWN, UNKNOWN])
    assert grid.occupied(np.array([[1.1], [1.6]]), np.array([3.9, 3.6])).shape == (2, 2)


def test_negate_swaps_black_and_white(tmp_path):
    pixels = np.array([[0, 254, 128]])  # 128 → 127: occupancy 0.5 either way
    grid = OccupancyGrid.from_yaml(_write_map(tmp_path, pixels, negate=1))
    np.testing.assert_array_equal(grid.cells, [[FREE, OCCUPIED, UNKNOWN]])


@pytest.mark.parametrize(
    ("mode", "keys", "expected"),
    [
        # occupancy (255 - c) / 255: 1, .8, .4, .2, .1, 0
        ("trinary", {}, [OCCUPIED, OCCUPIED, UNKNOWN, UNKNOWN, FREE, FREE]),
        (
            "scale",
            {"occupied_thresh": 0.5, "free_thresh": 0.3},
            [OCCUPIED, OCCUPIED, UNKNOWN, FREE, FREE, FREE],
        ),
    ],
)
def test_modes_and_thresholds(tmp_path, mode, keys, expected):
    pixels = np.array([[0, 51, 153, 204, 230, 255]])
    grid = OccupancyGrid.from_yaml(_write_map(tmp_path, pixels, mode=mode, **keys))
    np.testing.assert_array_equal(grid.cells[0], expected)


def test_raw_mode_reads_percentages(tmp_path):
    pixels = np.array([[0, 10, 50, 90, 100, 101, 255]])
    grid = OccupancyGrid.from_yaml(_write_map(tmp_path, pixels, mode="raw"))
    np.testing.assert_array_equal(
        grid.cells[0], [FREE, FREE, UNKNOWN, OCCUPIED, OCCUPIED, UNKNOWN, UNKNOWN]
    )


def test_colour_png_uses_the_mean_of_the_colour_channels(tmp_path):
    rgba = np.zeros((1, 3, 4), dtype=np.uint8)
    rgba[0, 0] = (0, 0, 0, 255)  # black: occupied
    rgba[0, 1] = (255, 255, 240, 0)  # near white, transparent: free
    rgba[0, 2] = (255, 0, 0, 255)  # red: mean 85, occupancy 0.67: occupied
    grid = OccupancyGrid.from_yaml(_write_map(tmp_path, rgba, name="map.png"))
    np.testing.assert_array_equal(grid.cells, [[OCCUPIED, FREE, OCCUPIED]])


def test_yaw_rotates_the_map_about_its_origin():
    # 1 x 3 cells of 1 m, the last occupied; turned a quarter counter-clockwise
    grid = OccupancyGrid.from_array([[False, False, True]], 1.0, (0.0, 0.0, np.pi / 2))
    assert grid.occupied(-0.5, 2.5)  # map (2.5, 0.5) lands at world (-0.5, 2.5)
    assert not grid.occupied(2.5, 0.5)
    assert not grid.line_of_sight([-0.5, 0.2], [-0.5, 3.5])
    assert grid.line_of_sight([0.5, 0.2], [0.5, 3.5])


def test_line_of_sight_is_invariant_under_rotating_map_and_points(rng):
    cells = rng.random((25, 30)) < 0.1
    phi = 0.7
    turn = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    origin = np.array([-0.4, 0.3])
    straight = OccupancyGrid.from_array(cells, 0.1, tuple(origin))
    turned = OccupancyGrid.from_array(cells, 0.1, (*(turn @ origin), phi))
    a, b = rng.uniform(-0.5, 3.5, (2, 500, 2))
    np.testing.assert_array_equal(
        straight.line_of_sight(a, b), turned.line_of_sight(a @ turn.T, b @ turn.T)
    )


BAD_YAML = [  # changes to a good YAML (None: remove the key), what the error says
    ({"image": None}, "key 'image' is missing"),
    ({"resolution": None}, "key 'resolution' is missing"),
    ({"resolution": -1.0}, "key 'resolution': must be positive"),
    ({"resolution": "fine"}, "key 'resolution': must be a number"),
    ({"origin": [0, 0]}, r"key 'origin': must be \[x, y, yaw\]"),
    ({"origin": [0, "a", 0]}, "key 'origin': must be a number"),
    ({"mode": "fancy"}, "key 'mode': unknown mode 'fancy'"),
    ({"negate": 2}, "key 'negate': must be 0 or 1"),
    ({"free_thresh": 0.9}, "keys 'free_thresh', 'occupied_thresh'"),
    ({"occupied_tresh": 0.6}, "unknown key 'occupied_tresh'"),
    ({"image": "absent.pgm"}, "key 'image': no such image file"),
]


@pytest.mark.parametrize(("keys", "message"), BAD_YAML)
def test_bad_yaml_is_one_error_naming_the_file_and_key(tmp_path, keys, message):
    path = _write_map(tmp_path, np.zeros((2, 2)))
    meta = yaml.safe_load(path.read_text())
    meta.update(keys)
    meta = {k: v for k, v in meta.items() if v is not None}
    path.write_text(yaml.safe_dump(meta))
    with pytest.raises(InputError, match=message) as caught:
        OccupancyGrid.from_yaml(path)
    assert str(caught.value).startswith(str(path))


def test_unreadable_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such occupancy map file"):
        OccupancyGrid.from_yaml(tmp_path / "none.yaml")
    path = _write_map(tmp_path, np.zeros((2, 2)))
    (tmp_path / "map.pgm").write_text("not an image")
    with pytest.raises(InputError, match="key 'image': cannot read"):
        OccupancyGrid.from_yaml(path)
    path.write_text("image: [unclosed")
    with pytest.raises(InputError, match="not a readable YAML file"):
        OccupancyGrid.from_yaml(path)
    path.write_text("- a list")
    with pytest.raises(InputError, match="mapping of keys"):
        OccupancyGrid.from_yaml(path)


# ------------------------------------------------------------ line of sight


def _sampled_line_of_sight(grid, a, b, n=20001):
    """Brute force: no point of a fine sampling of the segment in an occupied cell."""
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    points = a[:, None, :] + t * (b - a)[:, None, :]
    return ~grid.occupied(points[..., 0], points[..., 1]).any(axis=1)


@pytest.mark.slow
@pytest.mark.parametrize(("yaw", "density"), [(0.0, 0.08), (0.4, 0.08), (0.0, 0.003)])
def test_line_of_sight_matches_a_fine_sampler(rng, yaw, density):
    grid = OccupancyGrid.from_array(rng.random((30, 40)) < density, 0.1, (-0.3, 0.2, yaw))
    a, b = rng.uniform(-0.5, 4.5, (2, 400, 2))
    exact = grid.line_of_sight(a, b)
    sampled = _sampled_line_of_sight(grid, a, b)
    assert not np.any(exact & ~sampled)  # the sampler never finds a wall the traversal misses
    assert np.mean(exact == sampled) >= 0.99  # it misses only clipped corners
    assert 0.05 < exact.mean() < 0.95  # the test holds both outcomes


def test_a_one_cell_wall_is_never_jumped(rng):
    cells = np.zeros((40, 40), dtype=bool)
    cells[:, 20] = True  # straight, x in [2.0, 2.1)
    straight = OccupancyGrid.from_array(cells, 0.1)
    a = np.column_stack([rng.uniform(0, 2.0, 2000), rng.uniform(0, 4, 2000)])
    b = np.column_stack([rng.uniform(2.1, 4, 2000), rng.uniform(0, 4, 2000)])
    assert not straight.line_of_sight(a, b).any()
    assert straight.line_of_sight(a, a[::-1]).all()  # same side: always in sight
    # a staircase of cells touching only at corners, crossed exactly through the corners
    diagonal = OccupancyGrid.from_array(np.eye(40, dtype=bool)[::-1], 1.0)  # cells (i, i)
    corners = np.arange(1.0, 39.0)[:, None] * [1.0, 1.0]
    offset = rng.uniform(0.1, 0.9, (corners.shape[0], 1)) * [1.0, -1.0]
    assert not diagonal.line_of_sight(corners + offset, corners - offset).any()
    assert not diagonal.line_of_sight([[0.5, 30.0]], [[30.0, 0.5]]).any()
    # touching a wall's edge or corner counts as touching the wall
    block = OccupancyGrid.from_array(
        np.eye(1, 10, 5, dtype=bool), 1.0
    )  # cell x, y in [5, 6), [0, 1)
    np.testing.assert_array_equal(
        block.line_of_sight(
            [[0.0, 1.0], [0.0, 1.5], [5.5, 3.0]], [[9.0, 1.0], [9.0, 1.5], [6.5, -1.0]]
        ),
        [False, True, False],
    )


def test_line_of_sight_shapes_and_ends():
    grid = _wall_grid()
    ends = grid.line_of_sight([[0.0, 0.0]], np.array([[[0.5, 0.0]], [[1.0, 0.0]], [[1.5, 0.0]]]))
    assert ends.shape == (3, 1)
    np.testing.assert_array_equal(ends[:, 0], [True, False, False])  # (1, 0) is in the wall
    with pytest.raises(InputError, match="shape"):
        grid.line_of_sight([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])


# -------------------------------------------------------------------- build


def _two_flows_beside_a_wall(rng, n=1500):
    """Upwards left of the wall (x < 0.9), downwards right of it (x > 1.1)."""
    side = rng.random(n) < 0.5
    x = np.where(side, rng.uniform(0.0, 0.9, n), rng.uniform(1.1, 2.0, n))
    theta = np.where(side, UP, DOWN) + rng.normal(0, 0.15, n)
    frame = pd.DataFrame(
        {
            "time": np.sort(rng.uniform(0, 300, n)),
            "x": x,
            "y": rng.uniform(1.0, 3.0, n),
            "theta": theta % TWO_PI,
            "speed": rng.normal(1.0, 0.1, n).clip(0.05),
        }
    )
    frame.attrs.update(sensor="fixed", period=0.1)
    return frame


def _at(cliffmap, x, y):
    return int(np.flatnonzero(np.isclose(cliffmap.x, x) & np.isclose(cliffmap.y, y))[0])


def _weight_near(cliffmap, location, theta):
    """Share of the flows (the background left out) within 0.5 rad of ``theta``."""
    w, mu, cov = cliffmap.mixture(location)
    flows = ~undirected(cov)
    near = np.abs(angle_difference(mu[:, 0], theta)) < 0.5
    return float(w[near & flows].sum() / w[flows].sum())


@pytest.mark.slow
def test_a_wall_keeps_each_flow_on_its_side(rng, tmp_path):
    obs = _two_flows_beside_a_wall(rng)
    grid = _wall_grid()
    options = {"step": 0.5, "radius": 1.0, "bounds": (0.0, 2.0, 2.0, 2.0)}
    plain = build_map(obs, **options)
    walled = build_map(obs, occupancy=grid, **options)
    left, right = _at(plain, 0.5, 2.0), _at(plain, 1.5, 2.0)
    # without the wall, the locations near it mix both flows
    assert _weight_near(plain, left, DOWN) > 0.1
    assert _weight_near(plain, right, UP) > 0.1
    # with it, each side keeps its own
    assert _weight_near(walled, left, UP) == pytest.approx(1.0)
    assert _weight_near(walled, right, DOWN) == pytest.approx(1.0)
    ds = walled.dataset
    near = np.hypot(obs["x"] - 0.5, obs["y"] - 2.0) <= 1.0
    assert int(ds["n_observations"][left]) == int((near & (obs["x"] < 0.95)).sum())
    # no location inside the wall: kept in its place, skipped and flagged
    inside = _at(walled, 1.0, 2.0)
    assert walled.n_locations == plain.n_locations
    assert int(ds["n_components"][inside]) == 0
    assert int(ds["n_observations"][inside]) == 0
    assert np.isnan(float(ds["motion_probability"][inside]))
    assert float(ds["observation_ratio"][inside]) == 0.0
    np.testing.assert_array_equal(ds["occupancy"], [FREE, FREE, OCCUPIED, FREE, FREE])
    fitted = ds["n_components"].to_numpy() > 0
    assert not grid.occupied(walled.x[fitted], walled.y[fitted]).any()
    # the recorded grid survives a save and a load
    walled.save(tmp_path / "walled.nc")
    again = OccupancyGrid.from_dataset(load(tmp_path / "walled.nc").dataset)
    np.testing.assert_array_equal(again.cells, grid.cells)
    assert (again.resolution, again.origin) == (grid.resolution, grid.origin)


# ------------------------------------------------------------------- impute

LEFT_FLOW, RIGHT_FLOW = 0.3, 1.3


def _sources_beside_a_wall():
    """A sparse map: flow 0.3 rad at x = 0.5, flow 1.3 rad at x = 1.5, y = 1, 2, 3."""
    x, y = np.meshgrid([0.5, 1.5], [1.0, 2.0, 3.0])
    theta = np.where(x.ravel() < 1, LEFT_FLOW, RIGHT_FLOW)
    return CliffMap.from_components(
        x.ravel(),
        y.ravel(),
        [[1.0]] * 6,
        [[[t, 1.0]] for t in theta],
        [[np.diag([0.01, 0.005])]] * 6,
        np.ones(6),
        np.ones(6),
        attrs={"step": 1.0},
    )


@pytest.mark.parametrize("method", ["mc", "nw"])
def test_imputation_across_a_wall_draws_only_from_the_visible_side(method, monkeypatch):
    drawn_from = []
    real_draw = impute_module._Sources.draw

    def recording_draw(self, which, rng):
        drawn_from.append(self.x[which])
        return real_draw(self, which, rng)

    monkeypatch.setattr(impute_module._Sources, "draw", recording_draw)
    sparse, grid = _sources_beside_a_wall(), _wall_grid()
    options = {"kernel": 0.5, "step": 0.25, "bounds": (0.75, 1.25, 2.0, 2.0), "n_samples": 400}
    plain = impute(sparse, method, **options)
    assert np.any(np.concatenate(drawn_from) > 1)  # without the wall the right side is used
    drawn_from.clear()
    walled = impute(sparse, method, occupancy=grid, **options)
    left, inside, right = (_at(walled, x, 2.0) for x in (0.75, 1.0, 1.25))
    sides = [set(np.unique(xs > 1)) for xs in drawn_from]  # one draw call per target
    assert sorted(map(sorted, sides)) == [[False], [True]]  # each target drew from its own side
    if method == "mc":  # the mixtures: the far flow leaks in without the wall, not with it
        assert _weight_near(plain, left, RIGHT_FLOW) > 0.05
        assert _weight_near(walled, left, RIGHT_FLOW) == 0.0
        assert _weight_near(walled, right, LEFT_FLOW) == 0.0
    else:  # the kernel-weighted mean: pulled towards the far flow without the wall
        w, mu, _ = plain.mixture(left)
        assert angle_difference(mu[np.argmax(w), 0], LEFT_FLOW) > 0.05
        w, mu, _ = walled.mixture(left)
        assert abs(angle_difference(mu[np.argmax(w), 0], LEFT_FLOW)) < 0.03
        visible = np.hypot(sparse.x - 0.75, sparse.y - 2.0)[sparse.x < 1]
        assert float(walled.dataset["trust"][left]) == pytest.approx(trust_nw(visible, 0.5))
    # the target inside the wall sees nothing: no mixture, unknown p, no trust
    ds = walled.dataset
    assert int(ds["n_components"][inside]) == 0
    assert np.isnan(float(ds["motion_probability"][inside]))
    assert float(ds["trust"][inside]) == 0.0
    np.testing.assert_array_equal(ds["occupancy"], [FREE, OCCUPIED, FREE])
    assert OccupancyGrid.from_dataset(ds) is not None


def test_sub_grids_keep_the_recorded_occupancy():
    dense = _sources_beside_a_wall()
    dense.dataset.attrs.update(grid_nx=2, grid_ny=3)
    from cliffmap.occupancy import mask_occupied

    walled = CliffMap(mask_occupied(dense.dataset, _wall_grid()))
    sparse = sparse_map(walled, 1.0)
    np.testing.assert_array_equal(
        OccupancyGrid.from_dataset(sparse.dataset).cells, _wall_grid().cells
    )


# --------------------------------------------------------------- plot, CLI


def test_the_background_keeps_the_map_in_view():
    figure, ax = plt.subplots()
    cliffmap = _sources_beside_a_wall()
    plot_modes(cliffmap, ax)
    limits = ax.get_xlim(), ax.get_ylim()
    big = OccupancyGrid.from_array(np.ones((500, 500), dtype=bool), 0.1, (-20.0, -20.0))
    plot_occupancy(big, ax)
    assert (ax.get_xlim(), ax.get_ylim()) == limits
    (image,) = ax.get_images()
    rgba = image.get_array()
    assert rgba.shape == (500, 500, 4)
    assert image.get_zorder() < min(c.get_zorder() for c in ax.collections)
    plt.close(figure)


@pytest.fixture
def walled_inputs(tmp_path, rng):
    obs = _two_flows_beside_a_wall(rng, n=1200)
    csv = tmp_path / "flows.csv"
    pd.DataFrame(
        {
            "t": obs["time"],
            "x": obs["x"],
            "y": obs["y"],
            "vx": obs["speed"] * np.cos(obs["theta"]),
            "vy": obs["speed"] * np.sin(obs["theta"]),
        }
    ).to_csv(csv, index=False)
    path = _write_map(tmp_path, _walled(), resolution=RESOLUTION, origin=[*ORIGIN, 0.0])
    return csv, path


@pytest.mark.slow
def test_cli_build_impute_plot_with_occupancy(tmp_path, walled_inputs):
    csv, yaml_path = walled_inputs
    runner = CliRunner()
    out = tmp_path / "map.nc"
    args = [
        "build",
        str(csv),
        "--format",
        "csv",
        "--option",
        "vx=vx",
        "--option",
        "vy=vy",
        "--step",
        "0.5",
        "--radius",
        "0.5",
        "--bounds",
        "0,2,1.5,2.5",
        "-q",
    ]
    result = runner.invoke(cli, [*args, "--occupancy", str(yaml_path), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "3 locations in occupied cells skipped, 0 in unknown cells" in result.output
    built = load(out)
    assert (built.dataset["occupancy"] == OCCUPIED).sum() == 3
    figure = tmp_path / "modes.png"
    result = runner.invoke(cli, ["plot", str(out), "-o", str(figure)])
    assert result.exit_code == 0, result.output
    assert figure.stat().st_size > 0
    dense = tmp_path / "dense.nc"
    result = runner.invoke(
        cli,
        [
            "impute",
            str(out),
            "--spacing",
            "1",
            "--step",
            "0.5",
            "-q",
            "--occupancy",
            str(yaml_path),
            "-o",
            str(dense),
        ],
    )
    assert result.exit_code == 0, result.output
    assert (load(dense).dataset["occupancy"] == OCCUPIED).sum() == 3


def test_cli_bad_occupancy_is_one_line_and_no_output(tmp_path, walled_inputs):
    csv, yaml_path = walled_inputs
    yaml_path.write_text(yaml_path.read_text() + "mode: fancy\n")
    out = tmp_path / "map.nc"
    result = CliRunner().invoke(
        cli,
        [
            "build",
            str(csv),
            "--format",
            "csv",
            "--option",
            "vx=vx",
            "--option",
            "vy=vy",
            "-q",
            "--occupancy",
            str(yaml_path),
            "-o",
            str(out),
        ],
    )
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1
    assert str(yaml_path) in lines[0]
    assert "key 'mode'" in lines[0]
    assert not out.exists()


@pytest.mark.slow
def test_tiled_builds_see_the_walls_as_the_build_in_memory(rng):
    from cliffmap.build.driver import build_tiled, plan_for
    from cliffmap.build.tiles import TableSource

    obs = validate(_two_flows_beside_a_wall(rng))
    options = {"step": 0.5, "radius": 1.0, "occupancy": _wall_grid()}
    whole = build_map(obs, **options)
    plan = plan_for(obs, **options)
    for size in (1, 2):
        xr.testing.assert_identical(
            build_tiled(plan, TableSource(obs), tile=size).dataset, whole.dataset
        )
    assert (whole.dataset["occupancy"] == OCCUPIED).any()


def test_imputation_uses_the_walls_the_sparse_map_records():
    sparse, grid = _sources_beside_a_wall(), _wall_grid()
    recorded = CliffMap(mask_occupied(sparse.dataset, grid))
    options = {"kernel": 0.5, "step": 0.25, "bounds": (0.75, 1.25, 2.0, 2.0), "n_samples": 200}
    given = impute(sparse, "mc", occupancy=grid, **options)
    xr.testing.assert_identical(impute(recorded, "mc", **options).dataset, given.dataset)
    plain = impute(sparse, "mc", **options)
    assert not plain.dataset.equals(given.dataset)
