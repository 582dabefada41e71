#!/usr/bin/env bash
# The evidence for issue 12: for each of its 14 points, the command(s) that show it fixed,
# and ONE line on stdout per point:  N. <short name>: $ <command> -> <the output that shows it>
#
#     . .venv/bin/activate              # the cliffmap to check (PYTHONPATH=src for a clone)
#     bash benchmarks/issue12_points.sh > docs/issue12_points.txt
#
# Runs from the repository root (it cd's there), on small inputs: one ATC hour (and a second
# for the windows), Edinburgh tracks.24Aug.txt and 27Aug (the README snippet's day), the
# wind sessions, the CLiFF-LHMP THÖR1 reference map, and the bundled example day
# (src/cliffmap/data).  Data: ../shared/data, or $CLIFFMAP_DATA.  Scratch files go to a
# `mktemp -d` folder, removed at the end unless KEEP=1.  Progress display is left on (no -q)
# wherever a point is about progress.  Point 14 runs compliance-checker's `cchecker.py`
# ($CCHECKER, else /work/cc-venv/bin/cchecker.py, else one on PATH); install it in a venv
# of its own: python3 -m venv /work/cc-venv && /work/cc-venv/bin/pip install compliance-checker
# Without it, point 14 says so and shows the attributes instead.  About 3-4 minutes on 2 cores.
# A header (which cliffmap, the scratch folder) and the wall time go to stderr.
set -u
export OPENBLAS_NUM_THREADS=1
cd "$(dirname "${BASH_SOURCE[0]}")/.." || exit 2
ROOT=$PWD
DATA=${CLIFFMAP_DATA:-$ROOT/../shared/data}
DATA=$(cd "$DATA" && pwd) || { echo "no data folder $DATA" >&2; exit 2; }
ATC=$DATA/atc-20121024-1hz/split_data_random
EDI=$DATA/edinburgh-forum
WIND=$DATA/wind-wada2010
THOR=$DATA/thor-cliff-lhmp/reference_cliffmaps
BUNDLED=$ROOT/src/cliffmap/data/tracks.25Aug.txt.gz
TESTS=$ROOT/tests
PY=${PYTHON:-python}
CC=${CCHECKER:-/work/cc-venv/bin/cchecker.py}
[ -x "$CC" ] || CC=$(command -v cchecker.py || true)
T=$(mktemp -d)
[ "${KEEP:-0}" = 1 ] || trap 'rm -rf "$T"' EXIT
STARTED=$(date +%s)
echo "cliffmap: $($PY -c 'import cliffmap; print(cliffmap.__file__)') at $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null); scratch $T" >&2
cd "$T" || exit 2

# ------------------------------------------------------------------------------ helpers
# run NAME CMD...: run CMD, stdout to NAME.out, stderr to NAME.err (progress bars' \r made
# newlines, blank redraws dropped); NAME.rc holds the exit status.
run() {
    local name=$1; shift
    "$@" >"$name.out" 2>"$name.raw"
    echo $? >"$name.rc"
    tr '\r' '\n' <"$name.raw" | sed -e 's/\x1b\[A//g' -e 's/[[:space:]]*$//' | grep -v '^$' >"$name.err"
    return 0
}
rc() { cat "$1.rc"; }
# the last line of NAME.err that is not a progress bar
said() { grep -v -E '[0-9]+%\|' "$1.err" | tail -n 1; }
# NAME.err's first line matching a pattern
first() { grep -m 1 -E "$2" "$1.err"; }
# a status word: "ok" when every named run exited 0 without a traceback, else what failed
status() {
    local bad=""
    for n in "$@"; do
        if [ "$(rc "$n")" != 0 ] || grep -q Traceback "$n.err" "$n.out"; then
            bad="$bad $n(exit $(rc "$n"): $(tail -n 1 "$n.err"))"
        fi
    done
    if [ -z "$bad" ]; then echo ok; else echo "FAILED:$bad"; fi
}
point() { printf '%s\n' "$*"; }

# A 24 Aug 2009 map that points 6, 8, 10-14 read (built quietly: no point is about this build).
run forum24 cliffmap build "$EDI/tracks.24Aug.txt" -q -o forum24.nc

# ------------------------------------------------------------------------------ 1
cp "$ATC/atc-1024-9_train.csv" .
run ingest cliffmap ingest atc-1024-9_train.csv -o atc.store
run tiled cliffmap build atc.store --step 1 --radius 1 -o atc.nc
run tiled_j2 cliffmap build atc.store --step 1 --radius 1 -j 2 -o atc-j2.nc
run tiled_dask cliffmap build atc.store --step 1 --radius 1 --dask -j 2 -o atc-dask.nc
run file_dask cliffmap build atc-1024-9_train.csv --step 1 --radius 1 --dask -o atc9.nc
same=$(cmp -s atc.nc atc-j2.nc && cmp -s atc.nc atc-dask.nc && echo "byte-identical" || echo "NOT identical")
point "1. tiled builds with the progress bar: \$ cliffmap build atc.store --step 1 --radius 1 -o atc.nc" \
    "-> $(said tiled) [also -j 2, --dask -j 2 ($same to atc.nc), and" \
    "'build atc-1024-9_train.csv --dask': $(status tiled tiled_j2 tiled_dask file_dask)]"

# ------------------------------------------------------------------------------ 2
run windows cliffmap build "$ATC/atc-1024-9_train.csv" "$ATC/atc-1024-13_train.csv" \
    --window 3600 --utc-offset 32400 --step 1 --radius 1 -o hourly.nc
run windows_info cliffmap info hourly.nc
labels=$(grep -o -E '^window [0-9]+ \([0-9:-]+\)' windows_info.out | paste -sd ',' | sed 's/,/, /g')
point "2. --window over several epoch-time files: \$ cliffmap build atc-1024-9_train.csv" \
    "atc-1024-13_train.csv --window 3600 --utc-offset 32400 --step 1 --radius 1 -o hourly.nc" \
    "-> $(said windows); cliffmap info hourly.nc: $labels"

# ------------------------------------------------------------------------------ 3
run w_info cliffmap info hourly.nc --window 13:00
run w_plot cliffmap plot hourly.nc --window 13:00-14:00 -o hour13.png
run w_export cliffmap export hourly.nc --window 1 --to xml -o hour13.xml
run w_predict cliffmap predict hourly.nc "$ATC/atc-1024-13_test.csv" --window 13:00 --horizon 4 -o predicted.csv
run w_nowindow cliffmap plot hourly.nc -o any.png
point "3. a --window map file in info/plot/export/predict: \$ cliffmap predict hourly.nc" \
    "atc-1024-13_test.csv --window 13:00 --horizon 4 -o predicted.csv -> $(said w_predict)" \
    "[info --window 13:00: $(head -n 1 w_info.out), $(status w_info); plot: $(said w_plot);" \
    "export --to xml: $(said w_export); without --window: $(said w_nowindow)]"

# ------------------------------------------------------------------------------ 4
mkdir -p cold-demo cold-tiled
t0=$(date +%s.%N)
NUMBA_CACHE_DIR=$T/cold-demo run demo cliffmap demo -o demo
t1=$(date +%s.%N)
NUMBA_CACHE_DIR=$T/cold-tiled run cold_tiled cliffmap build atc.store --step 1 --radius 1 -o cold.nc
t2=$(date +%s.%N)
eta=$(grep -m 1 -E '^fitting: +[0-9]+%\|[^|]*\| [1-9][0-9]*/' demo.err | sed -E 's/.*\| ([0-9]+\/[0-9]+ \[[^]]*\]).*/\1/')
point "4. first run with an empty kernel cache: \$ NUMBA_CACHE_DIR=\$(mktemp -d) cliffmap demo -o demo" \
    "-> '$(first demo compiling)' before the bar, first bar step $eta, '$(said demo)'," \
    "$(printf '%.1f' "$(echo "$t1 - $t0" | bc)") s wall, $(status demo) [a first tiled build," \
    "cliffmap build atc.store with an empty cache: $(grep -c 'compiling the fitting kernels' cold_tiled.err)" \
    "compiling line before '$(grep -m 1 -o -E '^tiles: +0%.{0,40}' cold_tiled.err | sed 's/ *$//')'," \
    "$(printf '%.1f' "$(echo "$t2 - $t1" | bc)") s, $(status cold_tiled)]"

# ------------------------------------------------------------------------------ 5
cp "$WIND/air.csv" air.csv
cp "$WIND/air_1.csv" air_1.csv
run day1 cliffmap build air.csv --format station --at-stations --radius 0.5 -o day1.nc
run day2 cliffmap build air_1.csv --format station --at-stations --radius 0.5 -o day2.nc
run stability cliffmap stability day1.nc day2.nc -o stability.png --csv stability.csv
stations=$(( $(wc -l <stability.csv) - 1 ))
point "5. stability of the two wind sessions built as the README builds air.csv: \$ cliffmap" \
    "stability day1.nc day2.nc -o stability.png --csv stability.csv -> $(said stability)" \
    "($stations stations in stability.csv; builds: $(status day1 day2))"

# ------------------------------------------------------------------------------ 6
run nodask "$PY" -c "import sys; sys.modules['distributed'] = None; from cliffmap.cli import main; main()" \
    build atc-1024-9_train.csv --step 1 --radius 1 --dask -o nodask.nc
run empty_location cliffmap plot forum24.nc --layer location --location 0 -o location0.png
cliffmap info forum24.nc 2>pipe.err | head -n 1 >pipe.out
pipe_status=${PIPESTATUS[0]}
pipe_err=$(cat pipe.err)
point "6. one line, not a traceback: \$ cliffmap build ... --dask without Dask installed" \
    "(distributed hidden) -> '$(said nodask)' (exit $(rc nodask)); \$ cliffmap plot forum24.nc" \
    "--layer location --location 0 -o location0.png -> '$(said empty_location)' (exit" \
    "$(rc empty_location)); \$ cliffmap info forum24.nc | head -n 1 -> '$(cat pipe.out)', stderr" \
    "'${pipe_err:-}' (exit $pipe_status)"

# ------------------------------------------------------------------------------ 7
"$PY" - <<'EOF'
import numpy as np, pandas as pd
rng = np.random.default_rng(5)
n = 3000  # a logger at 10 Hz for 300 s: two flows, positions in a 4 m square, time in ms
first = np.arange(n) < n // 2
theta = np.where(first, 0.3, 3.5) + rng.normal(0, 0.2, n)
speed = np.where(first, 1.0, 0.6) + rng.normal(0, 0.1, n)
log = pd.DataFrame({"time": np.arange(n) * 100, "x": rng.uniform(0, 4, n), "y": rng.uniform(0, 4, n),
                    "u": speed * np.cos(theta), "v": speed * np.sin(theta)})
log.to_csv("log.csv", index=False, float_format="%.4f")
log.assign(time=np.arange(n)).rename(columns={"time": "frame"}).to_csv("frames.csv", index=False, float_format="%.4f")
EOF
run csv_time cliffmap build log.csv --format csv --option vx=u --option vy=v --option time_unit=ms -o m.nc
run csv_frames cliffmap build frames.csv --format csv --option t=frame --option vx=u --option vy=v --frame-rate 10 -o frames.nc
run atc_frames cliffmap build frames.csv --format atc --frame-rate 10 -o x.nc
cliffmap build --help >build_help.txt
keys=$(tr -s ' \n' ' ' <build_help.txt | grep -o 'The keys: csv: x, y, t (default t or time)' | head -n 1)
point "7. generic CSV with a 'time' column (README): \$ cliffmap build log.csv --format csv" \
    "--option vx=u --option vy=v --option time_unit=ms -o m.nc -> $(said csv_time); --help:" \
    "'${keys:-NO KEYS IN --help}, ...'; frames.csv --option t=frame --frame-rate 10:" \
    "$(cliffmap info frames.nc | grep 'total time') (3000 frames at 10/s); --format atc --frame-rate 10:" \
    "'$(said atc_frames)'"

# ------------------------------------------------------------------------------ 8
run lhmp_info cliffmap info "$THOR/thor1_cliff.csv"
run lhmp_plot cliffmap plot "$THOR/thor1_cliff.csv" -o thor1.png
run lhmp_export cliffmap export "$THOR/thor1_cliff.csv" --to xml -o thor1.xml
run ros_info cliffmap info thor1.xml
run ros_plot cliffmap plot thor1.xml --layer motion -o thor1-motion.png
run ros_export cliffmap export thor1.xml --to csv -o thor1-again.csv
cliffmap info forum24.nc >forum24_info.txt
cliffmap info day1.nc >day1_info.txt
long=$(cat forum24_info.txt day1_info.txt lhmp_info.out | grep -o -E '[0-9]+\.[0-9]+' \
    | sed -E 's/\.//; s/^0+//' | awk 'length($0) > 6' | wc -l)
point "8. info/plot/export of CLiFF-LHMP CSV and cliffmap_ros XML maps: \$ cliffmap info" \
    "thor1_cliff.csv -> $(grep '^fitted locations' lhmp_info.out) [plot: $(said lhmp_plot); export" \
    "--to xml: $(said lhmp_export); info/plot/export of thor1.xml: $(grep '^fitted locations' ros_info.out)," \
    "$(status lhmp_info lhmp_plot lhmp_export ros_info ros_plot ros_export)]; info forum24.nc:" \
    "'$(grep '^observations at locations' forum24_info.txt)'; info day1.nc (stations):" \
    "'$(grep '^grid' day1_info.txt)', $(grep -c '^step' day1_info.txt) step line; $long numbers" \
    "of more than 6 significant digits in the three"

# ------------------------------------------------------------------------------ 9
cp "$EDI/tracks.27Aug.txt" .
run snippet "$PY" - <<'EOF'
import cliffmap
observations = cliffmap.read("tracks.27Aug.txt")
flow_map = cliffmap.build_map(observations, step=0.5, radius=0.5, jobs=2)
flow_map.save("forum.nc")
flow_map = cliffmap.load("forum.nc")
index = int(flow_map.nearest(8.0, 6.0))
weights, means, covariances = flow_map.mixture(flow_map.nearest(8.0, 6.0))
empty = flow_map.mixture(100)[0].size
print(f"location {index} at ({flow_map.x[index]:g}, {flow_map.y[index]:g}): {weights.size} "
      f"components (mixture(100): {empty}, n_components[100] = "
      f"{int(flow_map.dataset['n_components'][100])})")
EOF
run at cliffmap plot forum.nc --layer location --at 8,6 -o at.png
point "9. locations by position: README snippet on 27 Aug, flow_map.mixture(flow_map.nearest(8.0," \
    "6.0)) -> $(tail -n 1 snippet.out); \$ cliffmap plot forum.nc --layer location --at 8,6 -o at.png" \
    "-> $(said at) ($(status snippet at))"

# ------------------------------------------------------------------------------ 10
run update cliffmap update forum24.nc "$BUNDLED" --decay 0.5 -o forum24u.nc
stages=$(for s in associating "new components" EM statistics; do grep -q -- "$s" update.err && printf '%s/' "$s"; done)
bars=$(grep -o -E 'fitting [0-9:]+-[0-9:]+ \([0-9]+/[0-9]+\)' windows.err | sort -u | paste -sd ',' | sed 's/,/, /g')
alive=$(cat tiled_dask.err file_dask.err | grep -c -E 'still alive|killing' || true)
"$PY" - <<'EOF' >interrupt.txt 2>&1
import glob, signal, subprocess, time
# the user's Ctrl-C after the first finished tiles (SIGINT to the command; restored in case
# this script runs with SIGINT ignored, as background jobs of a non-interactive shell do)
command = ["cliffmap", "build", "tracks.27Aug.txt", "-o", "ci.nc"]
build = subprocess.Popen(command, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
while build.poll() is None and not glob.glob(".ci.nc.checkpoint/tile-*.npz"):
    time.sleep(0.02)
time.sleep(0.2)
build.send_signal(signal.SIGINT)
err = build.communicate()[1].replace("\r", "\n")
lines = [l.strip() for l in err.splitlines() if l.strip() and "%|" not in l]
print(f"exit {build.returncode}: " + " / ".join(l for l in lines if "interrupted" in l or "--resume" in l))
EOF
run resume cliffmap build tracks.27Aug.txt -o ci.nc --resume
point "10. progress: \$ cliffmap update forum24.nc tracks.25Aug.txt.gz --decay 0.5 -o forum24u.nc" \
    "-> stages ${stages%/} shown, $(said update); --window bars: $bars; Dask builds: $alive" \
    "'still alive ... killing' lines; Ctrl-C in 'cliffmap build tracks.27Aug.txt -o ci.nc' ->" \
    "$(tail -n 1 interrupt.txt); then --resume -> $(said resume)"

# ------------------------------------------------------------------------------ 11
run p_modes cliffmap plot atc9.nc --layer modes -o atc-modes.png
run p_obs cliffmap plot atc9.nc --layer observations --data atc-1024-9_train.csv -o atc-observations.png
run p_motion cliffmap plot day1.nc --layer motion -o wind-motion.png
run p_trust cliffmap plot day1.nc --layer trust -o wind-trust.png
run p_location cliffmap plot forum24.nc --layer location -o forum-location.png
run p_wobs cliffmap plot day1.nc --layer observations --data air.csv -o wind-observations.png
"$PY" - <<'EOF' >pictures.txt 2>&1
import collections
import matplotlib
matplotlib.use("Agg")
from PIL import Image
import cliffmap
from cliffmap.plot import layers
# the layers as `cliffmap plot` draws them (cli/view.py: layers.map_figure, then plot_*)
atc, wind = cliffmap.load("atc9.nc"), cliffmap.load("day1.nc")
figure, ax = layers.map_figure(atc)
layers.plot_modes(atc, ax)
key = [a.text.get_text() for a in ax.artists if hasattr(a, "text")]
offsets = collections.Counter(map(tuple, ax.collections[0].get_offsets().round(6)))
width, height = Image.open("atc-modes.png").size
figure, ax = layers.map_figure(wind)
layers.plot_motion(wind, ax)
low, high = ax.collections[0].get_clim()
figure, ax = layers.map_figure(wind)
layers.plot_trust(wind, ax)
trust = ax.get_title().split(" (")[0]
figure = layers.plot_location(cliffmap.load("forum24.nc"), 400)
ticks = [t.get_text() for a in figure.axes for t in a.texts if t.get_text().startswith("θ=")]
observations = cliffmap.read("air.csv", "station")
figure, ax = layers.map_figure(wind)
layers.plot_observations(observations, ax)
obs_key = [a.text.get_text() for a in ax.artists if hasattr(a, "text")]
print(f"ATC modes {width / 150:g} x {height / 150:g} in (the map's aspect; 8 x 6 in the issue), {key[0]}, "
      f"<= {max(offsets.values())} "
      f"arrows per location; wind observations {obs_key[0]}; wind motion colours {low:g}-{high:g}; "
      f"wind trust '{trust}'; location cylinder labels {' '.join(ticks)}")
EOF
drawn=$(status p_modes p_obs p_motion p_trust p_location p_wobs)
point "11. pictures: \$ cliffmap plot atc9.nc --layer modes -o atc-modes.png (and observations" \
    "--data, motion, trust, location on ATC, wind, forum) -> $(said p_modes), $drawn;" \
    "$(tail -n 1 pictures.txt); before/after in docs/plots.md" \
    "($(ls "$ROOT"/docs/pictures/before-*.png | wc -l) pairs, docs/pictures)"

# ------------------------------------------------------------------------------ 12
run x_full cliffmap export forum24.nc --to xml -o forum24.xml
run x_csv cliffmap export forum24.nc --to csv -o forum24.csv
run x_sparse cliffmap export forum24.csv --to xml -o forum24-via-csv.xml
"$PY" - "$TESTS" <<'EOF' >ros.txt 2>&1
import sys
sys.path.insert(0, sys.argv[1])
import cliffmap_ros_rules as ros  # tests/: readFromXML + organizeAsGrid of the three versions
out = []
for name in ("forum24.xml", "forum24-via-csv.xml", "thor1.xml"):
    verdicts = set()
    for version in ros.VERSIONS:
        try:
            read = ros.check(name, version)
            verdicts.add(f"{read.columns}x{read.rows} = {len(read.locations)} cells, "
                         f"{sum(bool(l.distributions) for l in read.locations)} with a mixture")
        except (ros.ReaderError, ros.RuleViolation) as exc:
            verdicts.add(f"{version} {type(exc).__name__}: {exc}")
    out.append(f"{name} {' | '.join(sorted(verdicts))}")
unknown = open("forum24-via-csv.xml").read().count('<q unknown="true">1.0</q>')
print(f"{'; '.join(out)} (each as the 2019-03, 2019-11 and current readers organise it: ids 1..N "
      f"where they look, p/q numbers; unknown q written 1.0 unknown=\"true\": {unknown} locations)")
EOF
point "12. cliffmap_ros XML, full grid: \$ cliffmap export forum24.csv --to xml -o" \
    "forum24-via-csv.xml (a sparse map imported from CSV) -> $(said x_sparse); tests/cliffmap_ros_rules.check:" \
    "$(tail -n 1 ros.txt)"

# ------------------------------------------------------------------------------ 13
"$PY" - <<'EOF' >column11.txt 2>&1
import numpy as np, pandas as pd
import cliffmap
from cliffmap.io.maps.csv import read_csv
built = cliffmap.load("forum24.nc")
rows = pd.read_csv("forum24.csv", header=None)
n = built.dataset["n_observations"].to_numpy().astype(float)
fitted = built.dataset["n_components"].to_numpy() > 0
share = (n / n.max())[fitted]
per_location = rows.groupby([0, 1], sort=False)[10].first().to_numpy()
q = built.dataset["observation_ratio"].to_numpy()
back = read_csv("forum24.csv")
print(f"column 11 = n_observations / max over {per_location.size} locations (max |diff| "
      f"{np.abs(per_location - share).max():.1g}, {np.unique(per_location).size} distinct values, "
      f"1.0 at {int((per_location == 1).sum())}); q in forum24.nc kept: observation_ratio "
      f"[{np.nanmin(q):g}, {np.nanmax(q):g}]; read back as '{back.dataset['observation_share'].attrs['long_name']}'")
EOF
point "13. CLiFF-LHMP column 11: \$ cliffmap export forum24.nc --to csv -o forum24.csv ->" \
    "$(said x_csv); $(tail -n 1 column11.txt) (docs/interop.md, 'Column 11')"

# ------------------------------------------------------------------------------ 14
"$PY" - <<'EOF' >attrs.txt 2>&1
import xarray as xr
attrs = xr.open_dataset("forum24.nc").attrs
print(", ".join(f"{k}={attrs[k]!r}"[:40] for k in ("Conventions", "source", "step_units",
      "radius_units", "total_time_units")) + ", " + ", ".join(k for k in ("title", "history",
      "references", "vector_order", "covariance_flattening", "location_order") if k in attrs))
EOF
if [ -n "$CC" ] && [ -x "$CC" ]; then
    run cc "$CC" --test cf:1.11 forum24.nc
    summary=$(grep -v -E '^-+$' cc.out | grep -v '^ *$' | tail -n 1)
    "$CC" --test cf:1.11 -f json -o cc.json forum24.nc >/dev/null 2>&1
    points=$("$PY" -c "import json; r = json.load(open('cc.json'))['cf:1.11']; print(f\"{r['scored_points']}/{r['possible_points']} points, {r['high_count']} errors, {r['medium_count']} warnings, {r['low_count']} info\")" 2>/dev/null)
    others=""
    for f in hourly.nc day1.nc forum24u.nc; do
        others="$others $f: $("$CC" --test cf:1.11 "$f" 2>/dev/null | grep -v -E '^-+$' | grep -v '^ *$' | tail -n 1);"
    done
    point "14. netCDF and CF-1.11: \$ cchecker.py --test cf:1.11 forum24.nc -> $summary ($points;" \
        "compliance-checker $("$CC" -V 2>/dev/null | tail -n 1 | sed 's/.*version //');${others%;})" \
        "attrs: $(tail -n 1 attrs.txt)"
else
    point "14. netCDF and CF-1.11: compliance-checker not installed (no cchecker.py at $CC or on" \
        "PATH), not checked; attrs: $(tail -n 1 attrs.txt)"
fi

echo "wall time: $(( $(date +%s) - STARTED )) s" >&2
