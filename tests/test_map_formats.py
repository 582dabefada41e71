"""Map export and import: CLiFF-map XML (MATLAB / cliffmap_ros) and the CSV tables."""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import cliffmap.io.maps.csv as map_csv
import cliffmap.io.maps.xml as map_xml
from cliffmap.errors import InputError, MapFormatError
from cliffmap.io.maps.csv import read_csv, write_csv
from cliffmap.io.maps.netcdf import load
from cliffmap.io.maps.xml import read_xml, write_xml
from cliffmap.map import CliffMap
from conftest import data_path

TWO_PI = 2.0 * np.pi
COMPONENT_VARIABLES = ("weight", "mean_theta", "mean_speed", "covariance", "n_components")
LOCATION_VARIABLES = ("x", "y", "motion_probability", "observation_ratio")
EXTRA_VARIABLES = ("trust", "n_observations", "n_moving", "observed_time", "motion_time")


LHMP_FILES = ("atc-20121024-cliff.csv", "thor1_cliff.csv", "thor3_cliff.csv")
ONLINE_FILES = tuple(f"atc_1024_{h}_{h + 1}.csv" for h in range(9, 21))


def _random_cov(rng: np.random.Generator) -> np.ndarray:
    a = rng.standard_normal((2, 2))
    return a @ a.T + 0.01 * np.eye(2)  # off-diagonal terms, positive definite


@pytest.fixture
def sample_map() -> CliffMap:
    """Five locations with 0, 1, 2, 3, 1 components; θ near 0 and near 2π."""
    rng = np.random.default_rng(7)
    sizes = [0, 1, 2, 3, 1]
    weights, means, covs = [], [], []
    for size in sizes:
        weights.append(rng.dirichlet(np.ones(size)) if size else np.empty(0))
        theta = rng.uniform(0, TWO_PI, size)
        if size >= 2:
            theta[:2] = [1e-13, np.nextafter(TWO_PI, 0.0)]
        means.append(np.column_stack([theta, rng.uniform(0.1, 2.0, size)]))
        covs.append(np.array([_random_cov(rng) for _ in range(size)]).reshape(size, 2, 2))
    return CliffMap.from_components(
        x=[0.0, 0.5, 1.0, 0.0, 0.1 + 0.2],
        y=[0.0, 0.0, 0.0, 0.5, 0.5],
        weights=weights,
        means=means,
        covariances=covs,
        motion_probability=rng.uniform(size=5),
        observation_ratio=[1.0, 0.25, 1 / 3, 0.0, 0.7],
        trust=[1.0, 0.5, 1.0, 1.0, 0.9],
        n_observations=[0, 12, 40, 77, 5],
        n_moving=[0, 10, 33, 70, 5],
        observed_time=rng.uniform(1, 100, 5),
        motion_time=rng.uniform(0, 1, 5),
        attrs={"step": 0.5, "radius": 0.75},
    )


def _assert_same(a: CliffMap, b: CliffMap, names: tuple[str, ...]) -> None:
    for name in names:
        left, right = a.dataset[name].to_numpy(), b.dataset[name].to_numpy()
        assert np.array_equal(left, right, equal_nan=True), name


# ---------------------------------------------------------------- round trips
def test_xml_round_trip_is_exact(sample_map, tmp_path):
    back = read_xml(write_xml(sample_map, tmp_path / "map.xml"))
    _assert_same(sample_map, back, COMPONENT_VARIABLES + LOCATION_VARIABLES + EXTRA_VARIABLES)
    assert back.dataset.attrs["step"] == 0.5
    assert back.dataset.attrs["radius"] == 0.75
    assert back.dataset.attrs["pq_semantics"].startswith("cliffmap: p = T_m / T_o")


def test_csv_round_trip_is_exact_for_locations_with_components(sample_map, tmp_path):
    back = read_csv(write_csv(sample_map, tmp_path / "map.csv"))
    fitted = np.flatnonzero(sample_map.dataset["n_components"].to_numpy() > 0)
    assert back.n_locations == fitted.size == 4
    _assert_same(
        sample_map.__class__(sample_map.dataset.isel(location=fitted)),
        back,
        (*COMPONENT_VARIABLES, "x", "y", "motion_probability"),
    )
    assert np.isnan(back.dataset["observation_ratio"]).all()  # q̄ is not in the CSV
    counts = sample_map.dataset["n_observations"].to_numpy()
    assert (
        back.dataset["observation_share"].to_numpy().tolist()
        == (counts[fitted] / counts.max()).tolist()
    )


def test_csv_column_11_is_observation_count_over_max_count(sample_map, tmp_path):
    table = pd.read_csv(write_csv(sample_map, tmp_path / "map.csv"), header=None).to_numpy()
    counts = dict(
        zip(
            zip(sample_map.x, sample_map.y, strict=False),
            sample_map.dataset["n_observations"].values,
            strict=False,
        )
    )
    largest = max(counts.values())  # 77, at (0.0, 0.5)
    for row in table:
        assert row[10] == counts[(row[0], row[1])] / largest
    assert table[:, 10].max() == 1.0
    # q̄ (here 0.0 at the most observed location) stays in the netCDF only
    assert float(sample_map.dataset["observation_ratio"][3]) == 0.0


def test_csv_column_11_makes_cliff_lhmp_pick_the_most_observed_location(tmp_path):
    # CLiFF-LHMP trajectory_predictor._find_near_high_observed_SWGMM_in_cliffmap, its rule:
    # among the rows within the radius, the one with the largest column 11 (first on ties)
    def lhmp_pick(table, point, radius):
        near = np.flatnonzero(np.sum((table[:, 0:2] - point) ** 2, axis=1) < radius)
        best = None
        for index in near:
            if best is None or table[index, 10] > table[best, 10]:
                best = index
        return tuple(table[best, 0:2])

    cmap = CliffMap.from_components(
        [0.0, 1.0, 2.0],
        [0.0, 0.0, 0.0],
        [[1.0]] * 3,
        [[[0.0, 1.0]], [[1.0, 1.0]], [[2.0, 1.0]]],
        [[np.diag([0.1, 0.1])]] * 3,
        [0.5] * 3,
        [1.0] * 3,  # a fixed camera: q̄ = 1 everywhere
        n_observations=[5, 40, 12],
        attrs={"step": 1.0},
    )
    table = pd.read_csv(write_csv(cmap, tmp_path / "map.csv"), header=None).to_numpy()
    assert lhmp_pick(table, np.array([0.4, 0.0]), 1.0) == (1.0, 0.0)  # 40 > 5, not file order
    assert table[:, 10].tolist() == [5 / 40, 1.0, 12 / 40]
    back = read_csv(tmp_path / "map.csv")  # read back, written again: the same column
    assert (
        write_csv(back, tmp_path / "again.csv").read_bytes() == (tmp_path / "map.csv").read_bytes()
    )
    back.save(tmp_path / "map.nc")
    assert load(tmp_path / "map.nc").dataset["observation_share"].values.tolist() == [
        5 / 40,
        1.0,
        12 / 40,
    ]


def test_csv_loses_locations_without_components(sample_map, tmp_path):
    back = read_csv(write_csv(sample_map, tmp_path / "map.csv"))
    written = {(float(x), float(y)) for x, y in zip(back.x, back.y, strict=True)}
    assert (0.0, 0.0) not in written  # the location with no components
    assert len(written) == sample_map.n_locations - 1


def test_csv_has_11_columns_one_row_per_component(sample_map, tmp_path):
    table = pd.read_csv(write_csv(sample_map, tmp_path / "map.csv"), header=None)
    assert table.shape == (int(sample_map.dataset["n_components"].sum()), 11)
    weights, means, covs = sample_map.mixture(3)
    rows = table[(table[0] == 0.0) & (table[1] == 0.5)].to_numpy()
    assert np.array_equal(rows[:, 2:4], means)
    assert np.array_equal(rows[:, 4:8], covs.reshape(-1, 4))
    assert np.array_equal(rows[:, 8], weights)


def test_unknown_p_and_q_round_trip_as_nan(sample_map, tmp_path):
    ds = sample_map.dataset.copy(deep=True)
    ds["motion_probability"][:] = np.nan
    ds["observation_ratio"][:] = np.nan
    unknown = CliffMap(ds)
    xml_path = write_xml(unknown, tmp_path / "map.xml")
    root = ET.parse(xml_path).getroot()
    for tag in ("p", "q"):
        elements = root.findall(f"locations/location/{tag}")
        assert elements
        # a number for every reader (the 2019 cliffmap_ros throws on an empty <p/>; the
        # current one would assume 1), marked unknown for ours
        assert all(float(e.text) == 1.0 and e.get("unknown") == "true" for e in elements)
    for back in (read_xml(xml_path), read_csv(write_csv(unknown, tmp_path / "map.csv"))):
        assert np.isnan(back.dataset["motion_probability"]).all()
        assert np.isnan(back.dataset["observation_ratio"]).all()


def test_xml_is_what_cliffmap_ros_reads(sample_map, tmp_path):
    root = ET.parse(write_xml(sample_map, tmp_path / "map.xml")).getroot()
    assert root.tag == "map"
    assert root.get("version") == "0.1"
    params = root.find("parameters")
    assert [c.tag for c in params] == [
        "x_min",
        "x_max",
        "y_min",
        "y_max",
        "step",
        "radious",
        "wind",
    ]
    assert [float(params.find(t).text) for t in ("x_min", "x_max", "y_min", "y_max")] == [
        0.0,
        1.0,
        0.0,
        0.5,
    ]
    locations = root.find("locations")
    assert not locations.attrib  # ptree would read an attribute as a location
    assert {c.tag for c in locations} == {"location"}
    # the full 3 x 2 grid, row by row, 1-based; (1.0, 0.5) has no location: an empty filler
    assert [int(loc.find("id").text) for loc in locations] == [1, 2, 3, 4, 5, 6]
    assert [loc.get("filler") for loc in locations] == [None] * 5 + ["true"]
    sizes = [len(loc.findall("distribution")) for loc in locations]
    assert sizes == [*sample_map.dataset["n_components"].to_numpy().tolist(), 0]
    for loc in locations:
        assert [c.tag for c in loc][:4] == ["id", "pose", "p", "q"]
        for dist in loc.findall("distribution"):
            assert [c.tag for c in dist] == ["P", "M", "Cov"]
            assert [c.tag for c in dist.find("Cov")] == ["e_11", "e_12", "e_21", "e_22"]
    texts = [e.text for e in root.iter() if e.text and e.text.strip()]
    assert not any(t.strip().lower() in ("nan", "inf", "-inf") for t in texts)


def test_xml_marks_guessed_step_and_radius(sample_map, tmp_path):
    csv_map = read_csv(write_csv(sample_map, tmp_path / "map.csv"))  # no step, no radius
    xml_path = write_xml(csv_map, tmp_path / "map.xml")
    params = ET.parse(xml_path).getroot().find("parameters")
    assert params.find("step").get("assumed") == "true"
    # not on the lattice of the smallest spacing (0.2: x = 0.3 is not 0 + k 0.2), so the median
    # distance to the nearest neighbour, 0.4, with which no two locations share a cell
    assert float(params.find("step").text) == pytest.approx(0.4)
    assert params.find("radious").text == params.find("step").text
    assert "step" not in read_xml(xml_path).dataset.attrs


# ------------------------------------------------------------ reference maps
def _valid_rows(table: pd.DataFrame) -> pd.Series:
    """Rows with a positive definite covariance, computed independently of cliffmap."""
    c1, c2, c3, c4 = (table[i] for i in (4, 5, 6, 7))
    return (c1 > 0) & (c4 > 0) & (c1 * c4 - c2 * c3 > 0) & (table[8] >= 0)


def _check_reference(cmap: CliffMap, table: pd.DataFrame) -> None:
    assert cmap.n_locations == table.groupby([0, 1]).ngroups
    assert int(cmap.dataset["n_components"].sum()) == int(_valid_rows(table).sum())
    n = cmap.dataset["n_components"].to_numpy()
    mask = np.arange(cmap.dataset.sizes["component"])[None, :] < n[:, None]
    sums = cmap.dataset["weight"].to_numpy().sum(axis=1)
    np.testing.assert_allclose(sums[n > 0], 1.0, rtol=0, atol=1e-12)
    cov = cmap.dataset["covariance"].to_numpy()[mask]
    assert np.array_equal(cov[:, 0, 1], cov[:, 1, 0])
    assert (np.linalg.eigvalsh(cov) > 0).all()
    theta = cmap.dataset["mean_theta"].to_numpy()[mask]
    assert ((theta >= 0) & (theta < TWO_PI)).all()


@pytest.mark.parametrize("name", LHMP_FILES)
def test_lhmp_reference_maps_load(name):
    path = data_path("thor-cliff-lhmp", "reference_cliffmaps", name)
    cmap = read_csv(path, layout="lhmp", invalid="drop")
    _check_reference(cmap, pd.read_csv(path, header=None))
    assert "CLiFF-LHMP" in cmap.dataset.attrs["pq_semantics"]


@pytest.mark.parametrize("name", ONLINE_FILES)
def test_online_reference_maps_load(name):
    path = data_path("atc-20121024-1hz", "reference_cliffmaps_online", name)
    cmap = read_csv(path, layout="online", invalid="drop")
    table = pd.read_csv(path, header=None)
    _check_reference(cmap, table)
    counts = table.groupby([0, 1], sort=False)[9].max().to_numpy()
    assert np.array_equal(cmap.dataset["n_observations"].to_numpy(), counts)
    assert np.isnan(cmap.dataset["motion_probability"]).all()


def test_online_known_row_lands_in_the_right_slots():
    path = data_path("atc-20121024-1hz", "reference_cliffmaps_online", "atc_1024_9_10.csv")
    # first row: -41.0,-3.0,1.06367,2.9849,0.05227,0.00139,0.00139,0.06154,1.0,21
    cmap = read_csv(path, layout="auto", invalid="drop")
    weights, means, covs = cmap.mixture(0)
    assert (cmap.x[0], cmap.y[0]) == (-41.0, -3.0)
    assert weights.tolist() == [1.0]
    assert means.tolist() == [[2.9849, 1.06367]]  # (θ, ρ): the file has speed first
    assert covs.tolist() == [[[0.06154, 0.00139], [0.00139, 0.05227]]]  # cov4 = Σθθ
    assert int(cmap.dataset["n_observations"][0]) == 21
    assert cmap.dataset.attrs["input_format"] == "csv-online"


def test_lhmp_known_row_and_renormalisation():
    path = data_path("thor-cliff-lhmp", "reference_cliffmaps", "thor1_cliff.csv")
    # first row: -5.746,-4.643,3.9736,0.9864,0.13359,0.17457,0.17457,1.1367,0.83333,1,0.086957
    raw = read_csv(path, invalid="drop", normalize=False)
    weights, means, covs = raw.mixture(0)
    assert (raw.x[0], raw.y[0]) == (-5.746, -4.643)
    assert weights.tolist() == [0.83333]  # stored as is: pruned without renormalising
    assert means.tolist() == [[3.9736, 0.9864]]
    assert covs.tolist() == [[[0.13359, 0.17457], [0.17457, 1.1367]]]
    assert float(raw.dataset["motion_probability"][0]) == 1.0
    # column 11 is CLiFF-LHMP's count / max count, not q̄ (6 / 69 here)
    assert float(raw.dataset["observation_share"][0]) == 0.086957
    assert np.isnan(raw.dataset["observation_ratio"]).all()
    normalized = read_csv(path, layout="auto", invalid="drop")
    assert normalized.mixture(0)[0].tolist() == [1.0]
    assert normalized.dataset.attrs["renormalized_locations"] > 0


def test_reference_map_with_singular_covariances_is_refused_by_default():
    path = data_path("thor-cliff-lhmp", "reference_cliffmaps", "atc-20121024-cliff.csv")
    with pytest.raises(MapFormatError, match=r"row 249, column 5-8 .*positive definite"):
        read_csv(path)
    assert read_csv(path, invalid="drop").dataset.attrs["dropped_components"] == 36


# --------------------------------------------------------------------- layouts
def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_auto_layout_picks_by_column_count(tmp_path):
    online = _write(tmp_path / "o.csv", "1,2,1.5,0.5,0.04,0.01,0.01,0.09,1.0,7\n")
    lhmp = _write(tmp_path / "l.csv", "1,2,0.5,1.5,0.09,0.01,0.01,0.04,1.0,1,0.5\n")
    a, b = read_csv(online, layout="auto"), read_csv(lhmp, layout="auto")
    for cmap in (a, b):
        assert cmap.mixture(0)[1].tolist() == [[0.5, 1.5]]
        assert cmap.mixture(0)[2].tolist() == [[[0.09, 0.01], [0.01, 0.04]]]
    with pytest.raises(MapFormatError, match=r"row 1: 10 columns; expected 11"):
        read_csv(online, layout="lhmp")


def test_imported_theta_is_wrapped(tmp_path):
    path = _write(
        tmp_path / "o.csv", "0,0,1.0,-0.5,0.04,0,0,0.09,1.0,7\n1,0,1.0,7.0,0.04,0,0,0.09,1,7\n"
    )
    theta = read_csv(path, layout="online").dataset["mean_theta"].to_numpy()[:, 0]
    np.testing.assert_allclose(theta, [TWO_PI - 0.5, 7.0 - TWO_PI])


@pytest.mark.parametrize(("option", "value"), [("layout", "matlab"), ("invalid", "ignore")])
def test_unknown_options_are_refused(tmp_path, option, value):
    path = _write(tmp_path / "l.csv", "1,2,0.5,1.5,0.09,0.01,0.01,0.04,1.0,1,0.5\n")
    with pytest.raises(InputError, match=f"unknown {option}"):
        read_csv(path, **{option: value})


# ------------------------------------------------------------------ bad input
GOOD = "0,0,0.5,1.5,0.09,0.01,0.01,0.04,1.0,1,0.5"


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        (["", "   "], r"empty file"),
        ([GOOD, GOOD, "0,0,0.5,1.5"], r"row 3: 4 columns; expected 11"),
        (
            [GOOD, "0,1,0.5,abc,0.09,0.01,0.01,0.04,1.0,1,0.5"],
            r"row 2, column 4 \(rho\): not a num",
        ),
        (["0,0,0.5,1.5,0.09,0.01,0.01,0.04,nan,1,0.5"], r"row 1, column 9 \(weight\): .*finite"),
        (["0,0,0.5,1.5,0.09,0.01,0.01,0.04,-0.1,1,0.5"], r"row 1, column 9 \(weight\): .*negative"),
        ([GOOD, "0,1,0.5,1.5,0.01,0.09,0.09,0.04,1.0,1,0.5"], r"row 2, column 5-8 .*definite"),
        (["0,0,0.5,1.5,0.09,0.01,0.02,0.04,1.0,1,0.5"], r"row 1, column 5-8 .*not symmetric"),
        (["nan,0,0.5,1.5,0.09,0.01,0.01,0.04,1.0,1,0.5"], r"row 1, column 1 \(x\): .*finite"),
        (["0,0,inf,1.5,0.09,0.01,0.01,0.04,1.0,1,0.5"], r"row 1, column 3 \(theta\): .*finite"),
        (["0,0,0.5,1.5,nan,0.01,0.01,0.04,1.0,1,0.5"], r"row 1, column 5 \(cov_tt\): .*finite"),
        (["0,0,0.5,1.5,0.09,0.01,0.01,0.04,1.0,2,0.5"], r"row 1, column 10 \(p\): must be in"),
        ([GOOD, "0,0,0.5,1.5,0.09,0.01,0.01,0.04,1.0,1,0.6"], r"row 2, column 11 \(q\): differs"),
        ([GOOD, "1,0" + GOOD[3:], GOOD], r"row 3, column 1 \(x\): location \(0.0, 0.0\) alr"),
    ],
)
def test_bad_csv_names_row_and_column(tmp_path, rows, match):
    path = _write(tmp_path / "bad.csv", "\n".join(rows) + "\n")
    with pytest.raises(MapFormatError, match=match) as info:
        read_csv(path)
    assert str(path) in str(info.value)


def test_missing_csv_is_a_map_format_error(tmp_path):
    with pytest.raises(MapFormatError, match="no such file"):
        read_csv(tmp_path / "nope.csv")


def test_invalid_components_can_be_dropped(tmp_path):
    bad = "0,0,0.5,1.5,0.01,0.09,0.09,0.04,0.5,1,0.5"  # indefinite covariance
    path = _write(
        tmp_path / "m.csv", "\n".join([bad, GOOD.replace("1.0,1", "0.5,1"), "1,0" + bad[3:]]) + "\n"
    )
    cmap = read_csv(path, invalid="drop")
    assert cmap.dataset["n_components"].to_numpy().tolist() == [1, 0]  # 2nd location kept, empty
    assert cmap.mixture(0)[0].tolist() == [1.0]  # renormalised after the drop
    assert cmap.dataset.attrs["dropped_components"] == 2


# ------------------------------------------------------------------------ XML
MATLAB_XML = """<?xml version="1.0" encoding="utf-8"?>
<map version="0.1">
   <parameters>
      <x_min>-1</x_min><x_max>0</x_max><y_min>2</y_min><y_max>2</y_max>
      <step>1</step><radious>1</radious><wind>0</wind>
   </parameters>
   <locations>
      <location>
         <id>1</id><p/><q/>
         <pose><x>-1</x><y>2</y></pose>
         <p/>
      </location>
      <location>
         <id>2</id><p/><q/>
         <pose><x>0</x><y>2</y></pose>
         <p/>
         <distribution>
            <Cluster>-1</Cluster><P>0.5</P>
            <M><th>-0.25</th><r>1.3</r></M>
            <Cov><e_11>0.04</e_11><e_12>-0.01</e_12><e_21>-0.01</e_21><e_22>0.1</e_22></Cov>
         </distribution>
         <distribution>
            <Cluster>-1</Cluster><P>0.3</P>
            <M><th>3.7</th><r>1.2</r></M>
            <Cov><e_11>0.02</e_11><e_12>0.001</e_12><e_21>0.001</e_21><e_22>0.05</e_22></Cov>
         </distribution>
      </location>
   </locations>
   <locations_sparse>
      <location><id>1</id><pose><x>5</x><y>5</y></pose></location>
   </locations_sparse>
</map>
"""


def test_matlab_style_xml_loads(tmp_path):
    path = _write(tmp_path / "matlab.xml", MATLAB_XML)
    cmap = read_xml(path)
    assert cmap.n_locations == 2
    assert cmap.dataset["n_components"].to_numpy().tolist() == [0, 2]
    weights, means, covs = cmap.mixture(1)
    np.testing.assert_allclose(weights, [0.625, 0.375])  # 0.5, 0.3 renormalised
    assert means[0].tolist() == [TWO_PI - 0.25, 1.3]
    assert covs[0].tolist() == [[0.04, -0.01], [-0.01, 0.1]]
    assert np.isnan(cmap.dataset["motion_probability"]).all()  # empty <p/>
    attrs = cmap.dataset.attrs
    assert (attrs["step"], attrs["radius"], attrs["wind"]) == (1.0, 1.0, 0)
    assert attrs["ignored_sparse_locations"] == 1
    assert "MATLAB" in attrs["pq_semantics"]
    assert read_xml(path, normalize=False).mixture(1)[0].tolist() == [0.5, 0.3]


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("<P>0.5</P>", "", r"row 17: missing element <P> in distribution 1 of location 2"),
        ("<th>3.7</th>", "<th>north</th>", r"row 24: <th> in distribution 2 .*not a number"),
        ("<e_12>-0.01</e_12>", "<e_12>-0.01</e_12", r"row 20, column \d+: malformed XML"),
        ("<id>2</id>", "<id>two</id>", r"row 14: <id> in location 2 is not an integer"),
        ("<e_22>0.1</e_22>", "<e_22>-0.1</e_22>", r"row 20: <Cov> in distribution 1 .*definite"),
        ("<step>1</step>", "", r"row 3: missing element <step> in <parameters>"),
        ("<map version", "<mapx version", r"mismatched tag|not <map>"),
    ],
)
def test_bad_xml_names_line_and_element(tmp_path, old, new, match):
    assert old in MATLAB_XML
    path = _write(tmp_path / "bad.xml", MATLAB_XML.replace(old, new, 1))
    with pytest.raises(MapFormatError, match=match) as info:
        read_xml(path)
    assert str(path) in str(info.value)


BILLION_LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE map [
  <!ENTITY lol "lol">
  <!ENTITY lol1 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
  <!ENTITY lol2 "&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;">
  <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
  <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
  <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
  <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
  <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
  <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
  <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<map version="0.1"><parameters><x_min>&lol9;</x_min></parameters></map>
"""
XXE = """<?xml version="1.0"?>
<!DOCTYPE map [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>
<map version="0.1"><parameters><x_min>&xxe;</x_min></parameters></map>
"""
EXTERNAL_DTD = '<?xml version="1.0"?>\n<!DOCTYPE map SYSTEM "http://example.invalid/m.dtd">\n<map/>'


@pytest.mark.parametrize("text", [BILLION_LAUGHS, XXE, EXTERNAL_DTD], ids=["laughs", "xxe", "dtd"])
def test_entity_declarations_are_refused_quickly(tmp_path, text):
    path = _write(tmp_path / "evil.xml", text)
    start = time.perf_counter()
    with pytest.raises(MapFormatError, match=r"row 2: DOCTYPE and ENTITY declarations"):
        read_xml(path)
    assert time.perf_counter() - start < 1.0


def test_undeclared_entity_is_malformed(tmp_path):
    path = _write(tmp_path / "e.xml", MATLAB_XML.replace("<x_min>-1", "<x_min>&xxe;"))
    with pytest.raises(MapFormatError, match=r"row 4, column \d+: malformed XML: undefined entity"):
        read_xml(path)


# ---------------------------------------------------------------- atomicity
def _leftovers(directory: Path, name: str) -> list[Path]:
    return list(directory.glob(f".{name}.*"))


def test_failing_csv_write_leaves_old_file(sample_map, tmp_path, monkeypatch):
    target = _write(tmp_path / "map.csv", "old content\n")
    calls = []

    def fail_on_third(row):
        calls.append(row)
        if len(calls) == 3:
            raise OSError("disk full")
        return "partial,row\n"

    monkeypatch.setattr(map_csv, "_format_row", fail_on_third)
    with pytest.raises(InputError, match=r"cannot write the file \(disk full\)"):
        write_csv(sample_map, target)
    assert target.read_text() == "old content\n"
    assert not _leftovers(tmp_path, "map.csv")


def test_failing_xml_write_leaves_old_file(sample_map, tmp_path, monkeypatch):
    target = _write(tmp_path / "map.xml", "<old/>")

    def broken_write(self, file, *args, **kwargs):
        Path(file).write_text("<map><parameters>")
        raise OSError("disk full")

    monkeypatch.setattr(map_xml.ET.ElementTree, "write", broken_write)
    with pytest.raises(InputError, match=r"cannot write the file \(disk full\)"):
        write_xml(sample_map, target)
    assert target.read_text() == "<old/>"
    assert not _leftovers(tmp_path, "map.xml")


@pytest.mark.parametrize("writer", [write_csv, write_xml])
def test_invalid_map_is_not_exported(sample_map, tmp_path, writer):
    ds = sample_map.dataset.copy(deep=True)
    ds["covariance"][2, 1] = [[0.01, 0.5], [0.5, 0.01]]  # indefinite
    existing = _write(tmp_path / "existing", "keep me")
    with pytest.raises(InputError, match=r"location 2, component 1: cov: .*positive definite"):
        writer(CliffMap(ds), existing)
    assert existing.read_text() == "keep me"
    with pytest.raises(InputError):
        writer(CliffMap(ds), tmp_path / "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing"]
