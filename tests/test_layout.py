"""The package's layout (issue 11): old import paths, the one options table, the shared
command-line flags and error line, ``simulate --world``, module sizes and import cycles."""

from __future__ import annotations

import ast
import importlib
import inspect
import json
from pathlib import Path

import numpy as np
import pytest

import topo_slam
from topo_slam import options as opts
from topo_slam.cli import main

PACKAGE = Path(topo_slam.__file__).resolve().parent

# Every public name of the modules as they were before the layout of issue 11.
OLD_NAMES = {
    "simulation": [
        "TrueHypothesis", "Walk", "World", "default_world", "default_world_layout",
        "random_planar_world", "random_walk", "random_world", "scripted_walk",
        "true_hypothesis",
    ],
    "worlds": [
        "MeasurementLibrary", "OFFICE_CLEARANCE", "POLICIES", "PlacedWorld", "aliased_world",
        "explore_walk", "make_walk", "office_world", "voronoi_world",
    ],
    "maps": [
        "DEFAULTS", "FORMAT_NAME", "FORMAT_VERSION", "GvgMap", "MODES", "OccupancyGrid",
        "add_cli", "build_gvg", "clean_free_space", "extract_gvg", "hypothesis_correspondence",
        "hypothesis_slips", "load_map", "load_world", "read_image", "read_map_yaml", "run_gvg",
        "save_world", "world_stats",
    ],
    "logs": [
        "BEST_MAP_FORMAT", "DEFAULT_NOISE", "FORMAT_VERSION", "MeasurementLog", "NPZ_FORMAT",
        "PROG", "STEP_COLUMNS", "SUFFIXES", "add_cli", "add_simulate_cli", "from_walk",
        "read_jsonl", "read_log", "read_npz", "run_log", "run_simulate", "simulate_log",
        "true_hypothesis", "write_jsonl", "write_log", "write_npz",
    ],
    "experiments": [
        "COLUMNS", "EDGE_SD", "EVIDENCE_CASES", "EVIDENCE_CONFIGS", "EVIDENCE_LIMIT",
        "EVIDENCE_SD", "EXPERIMENTS", "EvidenceCase", "EvidenceSpec", "ExperimentRun",
        "ExperimentSpec", "GROUP_KEYS", "Record", "RunSpec", "TRIALS", "TrackerOptions",
        "TruthTracker", "VERTEX_SD", "WORLD_KINDS", "add_cli", "add_experiment_parser",
        "add_sweep_parser", "engine_refuses", "evidence_options", "evidence_specs",
        "evidence_sweep", "evidence_table", "evidence_walk", "evidence_world",
        "experiment_world", "format_evidence_table", "load_record", "run_evidence",
        "run_experiment", "run_paper_experiment", "run_spec", "run_sweep", "run_tracker",
        "simulate", "spec_setup", "spec_world", "sweep", "sweep_specs", "sweep_table",
        "verify_loss",
    ],
    "figures": [
        "figure6", "hypothesis_layout", "plot_hypotheses", "plot_map", "plot_truth_posterior",
        "plot_world", "save_experiment_figures",
    ],
    "plots": ["plot_gvg", "plot_hypothesis", "plot_top_hypotheses"],
    "export": ["to_networkx"],
    "argtypes": [
        "gate", "int_at_least", "nonnegative_float", "positive_float", "probability", "real",
        "threshold",
    ],
    "cli": ["DEMO_DEFAULTS", "PROG", "build_parser", "main", "run_demo", "subcommand"],
}  # fmt: skip


@pytest.mark.parametrize("module", sorted(OLD_NAMES))
def test_every_old_public_name_still_imports(module):
    mod = importlib.import_module(f"topo_slam.{module}")
    missing = [name for name in OLD_NAMES[module] if not hasattr(mod, name)]
    assert missing == []
    for name in getattr(mod, "__all__", ()):
        assert hasattr(mod, name), name


def test_old_names_are_the_new_objects():
    from topo_slam import experiments, logs, maps, simulation, worlds
    from topo_slam.cli import gvg, run, simulate
    from topo_slam.io import world_file

    assert worlds.make_walk is simulation.make_walk
    assert logs.true_hypothesis is simulation.true_hypothesis_from_states
    assert experiments.TruthTracker is simulation.TruthTracker
    assert maps.load_world is world_file.load_world and maps.run_gvg is gvg.run
    assert logs.run_log is run.run and logs.run_simulate is simulate.run
    assert experiments.run_experiment.__module__ == "topo_slam.cli.experiment"


# --------------------------------------------------------------------------------------
# One table of tracker options
# --------------------------------------------------------------------------------------


def test_the_options_table_is_the_engines_signature():
    params = inspect.signature(topo_slam.TopoSlam).parameters
    keywords = [p for p in params.values() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    assert [p.name for p in keywords] == [*opts.NOISE_KEYWORDS, *(o.keyword for o in opts.OPTIONS)]
    for p in keywords[len(opts.NOISE_KEYWORDS) :]:
        assert p.default == opts.DEFAULTS[p.name], p.name
    assert all(p.default is inspect.Parameter.empty for p in keywords[:2])
    assert topo_slam.TopoSlam.default_options() == opts.DEFAULTS


def test_a_default_tracker_has_the_tables_defaults():
    slam = topo_slam.TopoSlam(3, [1.0], edge_noise=1.0, vertex_noise=1.0)
    readable = [o for o in opts.OPTIONS if hasattr(slam, o.keyword)]
    assert len(readable) >= 10  # every option but the priors is an attribute
    for o in readable:
        assert getattr(slam, o.keyword) == o.default, o.keyword


def test_tracker_options_take_any_table_keyword():
    kw = {o.keyword: o.default for o in opts.OPTIONS}
    options = opts.TrackerOptions.from_kwargs(kw)
    assert options.kwargs() == kw
    topo_slam.TopoSlam(2, [0.0], edge_noise=1.0, vertex_noise=1.0, **options.kwargs())


# --------------------------------------------------------------------------------------
# The command line: the same tracker flags everywhere, one error line
# --------------------------------------------------------------------------------------

TRACKER_COMMANDS = {
    "demo": ["demo"],
    "run": ["run", "log.jsonl", "--out", "o"],
    "experiment": ["experiment", "1", "--out", "o"],
    "sweep": ["sweep"],
}


@pytest.mark.parametrize("command", sorted(TRACKER_COMMANDS))
def test_every_tracker_command_takes_every_tracker_flag(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = capsys.readouterr().out
    for o in opts.OPTIONS:
        if o.flag is not None:
            assert o.flag in text, (command, o.flag)
    assert "--no-planarity" in text
    argv = TRACKER_COMMANDS[command] + ["--max-hypotheses", "9", "--p-slip", "0.1"]
    argv += ["--likelihood", "predictive", "--revival", "3", "--collapse", "2.5"]
    argv += ["--threads", "1", "--no-planarity", "--degree-test", "off", "--self-loops"]
    args = topo_slam.cli.build_parser().parse_args(argv)
    many = command == "sweep"  # the grid options take several values there
    assert args.max_hypotheses == 9 and args.p_slip == 0.1 and args.likelihood == "predictive"
    assert args.revival == 3 and args.collapse == 2.5 and args.threads == 1
    assert args.degree_test is False and args.allow_self_loops is True
    assert args.planarity == ([False] if many else False)
    assert args.gate == ([16.0] if many else 16.0)


def test_sweep_grid_flags_keep_their_plural_names():
    parse = topo_slam.cli.build_parser().parse_args
    args = parse(["sweep", "--gates", "16", "none", "--thresholds", "0", "1e-9"])
    assert args.gate == [16.0, None] and args.posterior_threshold == [0.0, 1e-9]
    assert parse(["sweep", "--planarity", "on", "off"]).planarity == [True, False]


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize(
    "argv",
    [
        ["experiment", "1", "--steps", "3", "--no-progress", "--out"],
        ["sweep", "--seeds", "1", "--steps", "3", "--executor", "serial", "--out"],
    ],
)
def test_a_bad_out_is_one_line(tmp_path, capsys, argv):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main([*argv, str(blocker / "sub")]) == 1
    line = one_line(capsys)
    assert line.startswith(f"topo-slam {argv[0]}: ") and "file" in line


# --------------------------------------------------------------------------------------
# topo-slam simulate --world: a building's graph walked and tracked from the shell
# --------------------------------------------------------------------------------------


def test_gvg_then_simulate_world_then_run(tmp_path, capsys):
    pytest.importorskip("scipy")
    pytest.importorskip("skimage")
    pytest.importorskip("yaml")
    pytest.importorskip("PIL.Image")
    from tests.test_maps import ring_map, write_map
    from topo_slam.io import load_world
    from topo_slam.simulation import make_walk, true_hypothesis

    map_path = write_map(tmp_path, "ring", ring_map())
    assert main(["gvg", str(map_path), "--out", str(tmp_path), "--no-figure"]) == 0
    world_path = tmp_path / "ring.world.json"
    log_path = tmp_path / "walk.jsonl"
    argv = ["simulate", "--world", str(world_path), "--steps", "60", "--seed", "4"]
    argv += ["--start", "2", "--edge-sd", "0.05", "--vertex-sd", "0.02", "--out", str(log_path)]
    assert main(argv) == 0
    assert f"60 steps in {world_path} (8 places, 8 corridors)" in capsys.readouterr().out
    assert main(["run", str(log_path), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    doc = json.loads((tmp_path / "out" / "best_map.json").read_text())

    # The same walk and tracker, without the command line.
    world = load_world(world_path).world
    walk = make_walk(
        world, 60, np.random.default_rng(4), policy="no_reversal", start=2,
        edge_sd=0.05, vertex_sd=0.02,
    )  # fmt: skip
    slam = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, edge_noise=0.05**2,
        vertex_noise=0.02**2,
    )  # fmt: skip
    slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    truth = true_hypothesis(world, walk)
    assert doc["truth"]["world_vertex"] == list(truth.world_vertex)
    assert doc["truth"]["is_true"] == (slam.best().key() == truth.key())
    assert doc["truth"]["is_true"]  # a ring this small is closed in 60 steps
    assert doc["leaves"] == len(slam) and doc["log_likelihood"] == slam.best().log_likelihood


def test_simulate_world_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.world.json"
    bad.write_text("{}")
    out = str(tmp_path / "w.jsonl")
    assert main(["simulate", "--world", str(bad), "--out", out]) == 1
    assert "not a topo_slam world file" in one_line(capsys)
    assert main(["simulate", "--world", str(tmp_path / "none.json"), "--out", out]) == 1
    assert "none.json" in one_line(capsys)
    assert main(["simulate", "--start", "99", "--out", out]) == 1
    assert "start vertex 99 out of range" in one_line(capsys)


# --------------------------------------------------------------------------------------
# Sizes and import cycles
# --------------------------------------------------------------------------------------


def modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def test_no_module_is_longer_than_1000_lines():
    long = {n: len(p.read_text().splitlines()) for n, p in modules().items()}
    assert {n: k for n, k in long.items() if k > 1000} == {}


# The old names of experiment and sweep's command-line parts, imported on first use from
# the command line (which imports the experiments): not a cycle of the layout.
LAZY_OLD_NAMES = {("topo_slam.experiments", "topo_slam.cli"),
                  ("topo_slam.experiments", "topo_slam.cli.experiment"),
                  ("topo_slam.experiments", "topo_slam.cli.sweep")}  # fmt: skip


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The package modules that ``name`` imports anywhere (module level or in a function)."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            # Importing a.b.c loads the packages a and a.b first.
            parts = t.split(".")
            found |= {".".join(parts[:i]) for i in range(2, len(parts) + 1)} & known
    # A submodule's own packages are loading when it runs: importing them is no cycle.
    return {
        t
        for t in found
        if t != name and not name.startswith(t + ".") and (name, t) not in LAZY_OLD_NAMES
    }


def test_no_import_cycle():
    mods = modules()
    graph = {n: imports(n, p, set(mods)) for n, p in mods.items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(n, stack):
        state[n] = 1
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycles.append(stack[stack.index(m) :] + [m])
            elif m not in state:
                visit(m, [*stack, m])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert cycles == []
