"""LeRobot v3.0 datasets both ways: exports read back by pyarrow alone, a dataset written in
LeRobot's own layout imported, and demonstrations surviving export + import for training and JCAC."""

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from PIL import Image
from tensordict.nn import TensorDictSequential

from fabrivla_rl.cli import main
from fabrivla_rl.collectors import CollectConfig, DemoConfig, build_plan, collect, collect_demos
from fabrivla_rl.data import DemoDataset, RunBuffer
from fabrivla_rl.data.lerobot import export_lerobot, import_lerobot
from fabrivla_rl.data.lerobot.layout import DEFAULT_FPS
from fabrivla_rl.envs import get_suite
from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.policies import NoisyExpertPolicy
from fabrivla_rl.policies.fabrivla import FabriVLA, preset, save_policy
from fabrivla_rl.policies.fabrivla.batches import StepBatches
from fabrivla_rl.policies.fabrivla.config import for_suite
from fabrivla_rl.policies.fabrivla.data import build_samples
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder, word_tokenizer
from fabrivla_rl.policies.jcac import Calibration, JCACModule, ScaleHeadConfig, make_head
from fabrivla_rl.policies.jcac.decisions import expert_state_decisions
from fabrivla_rl.policies.loading import load_collection_policy
from tests.toy_suite import REFERENCE, TASKS

SUITE = get_suite(REFERENCE)
STRIDE = 3  # frames every 3 control steps: exported frames repeat


# -- an independent reader: pyarrow, pandas, PIL and json only ------------------------------
def read_lerobot(root: Path):
    info = json.loads((root / "meta" / "info.json").read_text())
    episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in episodes})
    paths = [root / info["data_path"].format(chunk_index=c, file_index=f) for c, f in files]
    data = pa.concat_tables([pq.read_table(p) for p in paths])
    tasks = pd.read_parquet(root / "meta" / "tasks.parquet")
    names = dict(zip(tasks["task_index"], tasks.index))
    return info, episodes, data, names, paths


def leaf_type(arrow_type):
    while hasattr(arrow_type, "value_type"):
        arrow_type = arrow_type.value_type
    return arrow_type


def column(data, key: str, feature: dict) -> np.ndarray:
    """The column as declared: dtype checked on the Arrow type, shape on every row."""
    col = data.column(key)
    shape = feature["shape"]
    if feature["dtype"] == "image":
        images = [np.asarray(Image.open(io.BytesIO(cell["bytes"]))) for cell in col.to_pylist()]
        assert {im.shape for im in images} == {tuple(shape)}, key
        return np.stack(images)
    assert leaf_type(col.type) == pa.from_numpy_dtype(np.dtype(feature["dtype"])), key
    if shape == [1]:
        assert not pa.types.is_list(col.type) and not pa.types.is_fixed_size_list(col.type), key
        return col.to_numpy()
    values = np.array(col.to_pylist(), dtype=feature["dtype"])
    assert values.shape == (len(data), *shape), key
    return values


# -- fixtures ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot") / "demos"
    config = DemoConfig(TASKS, suite=REFERENCE, split="dev", episodes=2, image_size=16, image_stride=STRIDE, workers=0)
    collect_demos(config, root, progress=False)
    return root


@pytest.fixture(scope="module")
def exported(demos):
    out = demos.parent / "demos_lerobot"
    # a tiny file limit: every episode opens a new data file, so the reader must follow the episodes table
    export_lerobot(demos, out, fps=15, instructions=dict(SUITE.instructions), max_file_mb=1e-4)
    return out


@pytest.fixture(scope="module")
def imported(exported):
    out = exported.parent / "demos_imported"
    import_lerobot(exported, out, suite=REFERENCE, tasks=SUITE.tasks, instructions=SUITE.instructions)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A closed-loop toy run with JCAC attached (a random, seeded scale head): radii are numbers."""
    torch.manual_seed(0)
    head = make_head(ScaleHeadConfig(kind="mlp", context_dim=4, state_dim=2, n_exec=4, action_dim=2, mlp_hidden=8))
    calibration = Calibration(
        alpha="1/10", n=99, q_hat=2.5, sigma_min=1e-3, head="random-mlp", calibration_fingerprint="test"
    )
    policy = TensorDictSequential(NoisyExpertPolicy(REFERENCE, 4, noise_std=0.05), JCACModule(head, calibration))
    out = tmp_path_factory.mktemp("lerobot_run") / "run"
    config = CollectConfig(image_size=16, thumbnail_size=8, workers=1)
    collect(build_plan(REFERENCE, "all", 2), out, policy, config, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny_policy(demos):
    """A tiny FabriVLA checkpoint (random weights, normalisers fitted): it reads the frames."""
    config = for_suite(preset("tiny"), REFERENCE)
    torch.manual_seed(0)
    model = FabriVLA(config)
    samples = build_samples(DemoDataset(demos), config.head.horizon, config.cameras, config.state_dim)
    model.action_norm.fit(samples.all_actions())
    model.state_norm.fit(samples.state)
    path = demos.parent / "tiny_policy"
    save_policy(model, path)
    tokenizer = word_tokenizer(256, REFERENCE)
    tokenizer.save_pretrained(path / "tokenizer")
    return str(path), model, tokenizer


# -- export ------------------------------------------------------------------------------
def test_a_demo_export_reads_back_with_pyarrow_alone(demos, exported):
    info, episodes, data, names, paths = read_lerobot(exported)
    source = list(DemoDataset(demos).episodes())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 15 and info["video_path"] is None
    assert info["total_episodes"] == len(source) == len(episodes) and len(paths) == len(source)
    assert info["total_frames"] == len(data) == sum(len(steps) for _, steps, _ in source)
    assert info["total_tasks"] == len({r.task for r, _, _ in source}) == len(names)
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(info["features"])
    values = {key: column(data, key, ft) for key, ft in info["features"].items()}
    assert np.array_equal(values["index"], np.arange(len(data)))
    assert np.allclose(values["timestamp"], values["frame_index"] / 15)
    image_key = "observation.images.top"
    assert "repeats" in info["features"][image_key]["info"]["fabrivla.frames"]
    for i, ((record, steps, frames), row) in enumerate(zip(source, episodes)):
        a, b = row["dataset_from_index"], row["dataset_to_index"]
        assert (row["episode_index"], row["length"], b - a) == (i, len(steps), len(steps))
        assert (row["fabrivla.task"], row["fabrivla.seed"]) == (record.task, record.seed)
        assert row["tasks"] == [SUITE.instructions[record.task]]
        assert (values["episode_index"][a:b] == i).all()
        assert np.array_equal(values["frame_index"][a:b], np.arange(len(steps)))
        assert {names[t] for t in values["task_index"][a:b]} == {SUITE.instructions[record.task]}
        assert np.array_equal(values["observation.state"][a:b], steps["observation", "state"].numpy())
        assert np.array_equal(values["action"][a:b], steps["action"].numpy())
        assert np.array_equal(values["fabrivla.raw_action"][a:b], steps["raw_action"].numpy())
        assert np.array_equal(values["next.reward"][a:b], steps["reward"].numpy().reshape(-1))
        assert np.array_equal(values["next.success"][a:b], steps["success"].numpy().reshape(-1))
        assert np.array_equal(values["fabrivla.has_frame"][a:b], steps["has_frame"].numpy())
        shown = frames["image", "top"][steps["frame_index"]].permute(0, 2, 3, 1).numpy()  # the newest frame per step
        assert np.array_equal(values[image_key][a:b], shown)
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    assert set(stats) == set(info["features"])
    assert all(s["count"] == [len(data)] for s in stats.values())
    state = values["observation.state"].astype(np.float64)
    assert np.allclose(stats["observation.state"]["mean"], state.mean(0))
    assert np.allclose(stats["observation.state"]["std"], state.std(0))
    assert np.allclose(stats["observation.state"]["min"], state.min(0))
    pixels = values[image_key].astype(np.float64) / 255  # (N, H, W, 3)
    assert np.array(stats[image_key]["mean"]).shape == (3, 1, 1)
    assert np.allclose(np.array(stats[image_key]["mean"]).reshape(3), pixels.mean((0, 1, 2)))
    assert np.allclose(np.array(stats[image_key]["max"]).reshape(3), pixels.max((0, 1, 2)))


def test_a_run_export_has_one_frame_per_decision_with_jcac_columns_and_episode_rows(run, tmp_path):
    out = tmp_path / "run_lerobot"
    export_lerobot(run, out)
    info, episodes, data, names, _ = read_lerobot(out)
    buffer = RunBuffer(run)
    rows = [r for r in buffer.episode_rows() if r.decisions]
    decisions = buffer.decisions()
    assert info["fps"] == max(1, round(DEFAULT_FPS / buffer.settings()["n_exec"]))
    assert info["total_frames"] == len(data) == len(decisions) == sum(r.decisions for r in rows)
    values = {key: column(data, key, ft) for key, ft in info["features"].items()}
    radius = decisions["radius"].numpy()
    assert np.isfinite(radius).all() and radius.std() > 0
    assert np.array_equal(values["fabrivla.jcac.radius"], radius)
    assert np.array_equal(values["fabrivla.jcac.max_radius"], decisions["max_radius"].numpy())
    assert np.array_equal(values["fabrivla.jcac.sigma"], decisions["sigma"].numpy())
    assert np.array_equal(values["action"], decisions["executed"].numpy())
    assert np.array_equal(values["fabrivla.prefix"], decisions["prefix"].numpy())
    assert np.array_equal(values["fabrivla.step"], decisions["step"].numpy())
    assert np.array_equal(values["observation.state"], decisions["observed_state"].numpy())
    assert np.array_equal(values["observation.images.top"], decisions["thumbnail", "top"].permute(0, 2, 3, 1).numpy())
    for i, (row, episode) in enumerate(zip(rows, episodes)):
        a, b = episode["dataset_from_index"], episode["dataset_to_index"]
        assert episode["length"] == row.decisions == b - a and episode["episode_index"] == i
        assert (episode["fabrivla.success"], episode["fabrivla.length"]) == (row.success, row.length)
        assert (episode["fabrivla.condition"], episode["fabrivla.item"]) == (row.condition, row.item)
        assert episode["fabrivla.max_radius"] == pytest.approx(row.max_radius)
        assert np.array_equal(values["next.done"][a:b], np.arange(b - a) == b - a - 1)
        assert names[values["task_index"][a]] == row.task  # no instructions given: the task names
    assert json.loads((out / "meta" / "fabrivla.json").read_text())["frames"] == "one LeRobot frame per decision"


# -- import ------------------------------------------------------------------------------
LENGTHS = (5, 7, 4)
TASK_OF = ("reach the goal on the left", "reach-right", "go left")  # an instruction, a task name, neither


def write_foreign(root: Path, size=(12, 12), version="v3.0") -> dict:
    """A LeRobot dataset written the way LeRobot lays it out (its key names, two data files), no code of ours."""
    rng = np.random.default_rng(0)
    h, w = size
    features = {
        "observation.images.front": {"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]},
        "observation.images.wrist": {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": [2], "names": ["dx", "dy"]},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
    } | {k: {"dtype": d, "shape": [1], "names": None} for k, d in [("timestamp", "float32")]}
    for key in ("frame_index", "episode_index", "index", "task_index"):
        features[key] = {"dtype": "int64", "shape": [1], "names": None}
    strings = list(dict.fromkeys(TASK_OF))
    source, start, tables = [], 0, {0: [], 1: []}
    episode_rows = []
    for e, length in enumerate(LENGTHS):
        images = rng.integers(0, 256, (length, h, w, 3), dtype=np.uint8)
        cells = []
        for t, im in enumerate(images):
            buffer = io.BytesIO()
            Image.fromarray(im).save(buffer, format="PNG")
            cells.append({"bytes": buffer.getvalue(), "path": f"frame-{t:06d}.png"})
        ep = {
            "state": rng.normal(size=(length, 2)).astype(np.float32),
            "action": rng.uniform(-1, 1, (length, 2)).astype(np.float32),
            "reward": rng.normal(size=length).astype(np.float32),
            "images": images,
        }
        source.append(ep)
        file = 0 if e < 2 else 1
        table = pa.table(
            {
                "observation.images.front": pa.array(cells, pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
                "observation.state": pa.array(ep["state"].tolist(), pa.list_(pa.float32())),  # variable-length lists
                "action": pa.FixedSizeListArray.from_arrays(pa.array(ep["action"].reshape(-1)), 2),
                "next.reward": pa.array(ep["reward"]),
                "next.done": pa.array(np.arange(length) == length - 1),
                "timestamp": pa.array((np.arange(length) / 10).astype(np.float32)),
                "frame_index": pa.array(np.arange(length)),
                "episode_index": pa.array(np.full(length, e)),
                "index": pa.array(np.arange(start, start + length)),
                "task_index": pa.array(np.full(length, strings.index(TASK_OF[e]))),
            }
        )
        tables[file].append(table)
        episode_rows.append(
            {
                "episode_index": e,
                "tasks": [TASK_OF[e]],
                "length": length,
                "data/chunk_index": 0,
                "data/file_index": file,
                "dataset_from_index": start,
                "dataset_to_index": start + length,
            }
        )
        start += length
    for file, parts in tables.items():
        path = root / "data" / "chunk-000" / f"file-{file:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(parts), path)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episode_rows), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    pd.DataFrame({"task_index": range(len(strings))}, index=pd.Index(strings, name="task")).to_parquet(
        root / "meta" / "tasks.parquet"
    )
    info = {
        "codebase_version": version,
        "robot_type": "point mass",
        "total_episodes": len(LENGTHS),
        "total_frames": start,
        "total_tasks": len(strings),
        "chunks_size": 1000,
        "fps": 10,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return {"episodes": source, "info": info}


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    root = tmp_path_factory.mktemp("foreign") / "lerobot"
    return root, write_foreign(root)


FOREIGN = {"key_map": {"observation.images.front": "top"}, "task_map": {"go left": "reach-left"}}


def _import(src, out, **options):
    kwargs = {"suite": REFERENCE, "tasks": SUITE.tasks, "instructions": SUITE.instructions} | FOREIGN | options
    return import_lerobot(src, out, **kwargs)


def test_a_dataset_in_lerobots_layout_imports_as_demonstrations(foreign, tmp_path):
    root, written = foreign
    summary = _import(root, tmp_path / "imported", state_dim=2, action_dim=2)
    assert summary["episodes"] == len(LENGTHS) and summary["cameras"] == ["top"] and summary["image_size"] == 12
    data = DemoDataset(tmp_path / "imported")
    assert data.suite == REFERENCE and data.tasks == list(SUITE.tasks)
    by_seed = {record.seed: (record, steps, frames) for record, steps, frames in data.episodes()}
    assert sorted(by_seed) == list(range(len(LENGTHS)))  # ids synthesised from episode_index
    expected_tasks = ("reach-left", "reach-right", "reach-left")
    for e, source in enumerate(written["episodes"]):
        record, steps, frames = by_seed[e]
        length = LENGTHS[e]
        assert (record.task, record.length, record.kept) == (expected_tasks[e], length, True)
        assert record.success and record.first_success_step == length - 1  # no next.success: a demonstration
        assert torch.equal(steps["observation", "state"], torch.from_numpy(source["state"]))
        assert torch.equal(steps["action"], torch.from_numpy(source["action"]))
        assert torch.equal(steps["raw_action"], steps["action"])
        assert torch.equal(steps["reward"].reshape(-1), torch.from_numpy(source["reward"]))
        assert steps["terminated"].reshape(-1).tolist() == [t == length - 1 for t in range(length)]
        assert steps["privileged", "observation"].shape == (length, 0)
        assert steps["has_frame"].all() and torch.equal(steps["frame_index"], torch.arange(length))
        assert (steps["task_index"] == SUITE.tasks.index(record.task)).all()
        assert torch.equal(frames["image", "top"], torch.from_numpy(source["images"]).permute(0, 3, 1, 2))
    samples = build_samples(data, 4, ("top",), 2)  # what training reads
    assert len(samples) == sum(LENGTHS) and samples.task_names() == list(SUITE.tasks)

    resized = _import(root, tmp_path / "resized", image_size=8, episodes=[1])
    _, steps, frames = next(DemoDataset(tmp_path / "resized").episodes())
    assert resized["episodes"] == 1 and len(steps) == LENGTHS[1]
    assert frames["image", "top"].shape == (LENGTHS[1], 3, 8, 8)
    assert DemoDataset(tmp_path / "resized").manifest()["settings"]["image_size"] == 8


def _no_info(root):
    (root / "meta" / "info.json").unlink()


def _edit_info(**changes):
    def edit(root):
        info = json.loads((root / "meta" / "info.json").read_text())
        for key, value in changes.items():
            if key == "front_shape":
                info["features"]["observation.images.front"]["shape"] = value
            else:
                info[key] = value
        (root / "meta" / "info.json").write_text(json.dumps(info))

    return edit


@pytest.mark.parametrize(
    "change, options, error, message",
    [
        (_no_info, {}, DataError, "no meta/info.json"),
        (_edit_info(codebase_version="v2.1"), {}, DataError, "LeRobot v2.1 dataset"),
        (None, {"key_map": {"observation.images.side": "top"}}, ConfigurationError, "not a feature"),
        (None, {"key_map": {"observation.images.wrist": "top"}}, DataError, "video feature"),
        (None, {"state_dim": 3}, DataError, "shape mismatch: observation.state has shape [2]"),
        (_edit_info(front_shape=[16, 16, 3]), {}, DataError, "image size mismatch"),
        (None, {"task_map": {}}, ConfigurationError, "'go left=TASK'"),
    ],
    ids=["no-info", "version", "absent-key", "video", "shape", "image-size", "task"],
)
def test_bad_lerobot_input_is_one_clear_line(foreign, tmp_path, change, options, error, message):
    root = tmp_path / "src"
    shutil.copytree(foreign[0], root)
    if change is not None:
        change(root)
    with pytest.raises(error) as caught:
        _import(root, tmp_path / "out", **options)
    assert message in str(caught.value) and "\n" not in str(caught.value)
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".tmp-*"))  # nothing half-written


# -- round trip --------------------------------------------------------------------------
def test_export_then_import_gives_the_same_training_batches(demos, imported, tiny_policy):
    _, model, tokenizer = tiny_policy
    cfg = model.config
    a = build_samples(DemoDataset(demos), cfg.head.horizon, cfg.cameras, cfg.state_dim)
    b = build_samples(DemoDataset(imported), cfg.head.horizon, cfg.cameras, cfg.state_dim)
    assert len(a) == len([t for _, s, _ in DemoDataset(demos).episodes() for t in s["has_frame"].nonzero()])
    for name in ("frames", "state", "actions", "action_is_pad", "task_index", "episode_seed"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert (a.tasks, a.task_instructions) == (b.tasks, b.task_instructions)
    prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
    options = {"seed": 3, "batch": 4, "horizon": cfg.head.horizon, "width": cfg.head.action_dim}
    batches = [StepBatches(s, prompts, model.backbone.image_size, **options) for s in (a, b)]
    for step in (0, 1):
        (inputs_a, (eps_a, t_a)), (inputs_b, (eps_b, t_b)) = batches[0][step][0], batches[1][step][0]
        assert inputs_a.keys() == inputs_b.keys()
        assert all(torch.equal(inputs_a[k], inputs_b[k]) for k in inputs_a)
        assert torch.equal(eps_a, eps_b) and torch.equal(t_a, t_b)


def test_jcac_expert_state_decisions_are_the_same_on_the_imported_dataset(demos, imported, tiny_policy):
    for spec in (tiny_policy[0], "expert"):  # FabriVLA reads the frames, the scripted expert the privileged state
        loaded = load_collection_policy(spec, suite=None if spec != "expert" else REFERENCE)
        a = expert_state_decisions(loaded.module, DemoDataset(demos), loaded.n_exec, progress=False)
        b = expert_state_decisions(loaded.module, DemoDataset(imported), loaded.n_exec, progress=False)
        assert len(a) == len(b) == len(DemoDataset(demos).records())
        for key in ("prefix", "reference", "observed_state", "state", "context", "step", "seed", "task_index"):
            assert torch.equal(a[key], b[key]), (spec, key)


# -- the commands --------------------------------------------------------------------------
def test_the_commands_export_and_import(demos, tmp_path, capsys):
    out, back = tmp_path / "lr", tmp_path / "back"
    assert main(["export-lerobot", str(demos), str(out), "--fps", "12", "--repo-id", "me/toy-demos"]) == 0
    assert "one per control step" in capsys.readouterr().out
    assert json.loads((out / "meta" / "info.json").read_text())["fps"] == 12
    assert "me/toy-demos" in (out / "README.md").read_text()
    assert main(["import-lerobot", str(out), str(back), "--suite", REFERENCE, "--episodes", "1:3"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    source = [r for r in DemoDataset(demos).records() if r.kept][1:3]
    assert [(r.task, r.seed) for r in DemoDataset(back).records()] == [(r.task, r.seed) for r in source]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["export-lerobot", "{missing}", "{out}"], "does not exist"),
        (["export-lerobot", "{demos}", "{full}"], "is not empty"),
        (["import-lerobot", "{missing}", "{out}", "--suite", REFERENCE], "does not exist"),
        (["import-lerobot", "{exported}", "{out}", "--suite", REFERENCE, "--map", "nonsense"], "LEROBOT_KEY=NAME"),
        (["import-lerobot", "{exported}", "{out}", "--suite", REFERENCE, "--map", "obs.cam=top"], "not a feature"),
        (["import-lerobot", "{exported}", "{out}", "--suite", REFERENCE, "--episodes", "a:b"], "START:STOP"),
    ],
    ids=["export-missing", "export-full", "import-missing", "bad-map", "absent-map", "bad-episodes"],
)
def test_bad_command_input_is_one_line_and_exit_2(demos, exported, tmp_path, capsys, argv, message):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    places = {"missing": tmp_path / "nowhere", "out": tmp_path / "out", "full": tmp_path / "full"}
    places |= {"demos": demos, "exported": exported}
    assert main([a.format(**places) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and argv[0] in err[0]
