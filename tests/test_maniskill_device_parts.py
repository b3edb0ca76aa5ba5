"""The packing of ManiSkill3 for the GPU machines: the trim keeps what the suite loads, the parts join back."""

import base64
import hashlib
import importlib.util
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("parts", ROOT / "scripts" / "maniskill_device_parts.py")
parts = importlib.util.module_from_spec(spec)
spec.loader.exec_module(parts)


def test_the_trimmed_wheel_keeps_code_metadata_the_panda_and_the_table_and_a_true_record(tmp_path):
    files = {
        "mani_skill/envs/tasks/pick_cube.py": b"print('code')\n",
        "mani_skill/assets/partnet_mobility/meta/info.json": b"{}",  # small metadata read at import
        "mani_skill/assets/robots/panda/panda_v2.urdf": b"<robot/>",
        "mani_skill/assets/robots/panda/franka_description/meshes/link0.glb": b"m" * 200_000,
        "mani_skill/assets/robots/panda/realsense2_description/d435.stl": b"r" * 200_000,
        "mani_skill/assets/robots/fetch/fetch.urdf": b"<robot/>",
        "mani_skill/assets/environment_maps/sky.ktx": b"e" * 200_000,
        "mani_skill/utils/scene_builder/table/assets/table.glb": b"t" * 200_000,
        "mani_skill/utils/scene_builder/replicacad/data/scene.glb": b"s" * 200_000,
        "mani_skill-3.0.1.dist-info/RECORD": b"stale\n",
    }
    wheel = tmp_path / "mani_skill-3.0.1-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    (tmp_path / "out").mkdir()
    trimmed = parts.trim_maniskill(wheel, tmp_path / "out")
    with zipfile.ZipFile(trimmed) as z:
        names = set(z.namelist())
        record = z.read("mani_skill-3.0.1.dist-info/RECORD").decode().splitlines()
        kept = {n: z.read(n) for n in names}
    assert names == {
        "mani_skill/envs/tasks/pick_cube.py",
        "mani_skill/assets/partnet_mobility/meta/info.json",
        "mani_skill/assets/robots/panda/panda_v2.urdf",
        "mani_skill/assets/robots/panda/franka_description/meshes/link0.glb",
        "mani_skill/utils/scene_builder/table/assets/table.glb",
        "mani_skill-3.0.1.dist-info/RECORD",
    }
    for line in record[:-1]:
        name, digest, size = line.split(",")
        want = base64.urlsafe_b64encode(hashlib.sha256(kept[name]).digest()).rstrip(b"=").decode()
        assert digest == f"sha256={want}" and int(size) == len(kept[name])
    assert len(record) == len(names)


def test_the_parts_respect_their_size_and_join_back_byte_for_byte(tmp_path):
    big, small = tmp_path / "big.whl", tmp_path / "small.whl"
    big.write_bytes(bytes(range(256)) * 1000)  # 256 000 bytes: cut across parts
    small.write_bytes(b"x" * 5000)
    folders = parts.cut([small, big], tmp_path / "parts", part_bytes=100_000)
    assert len(folders) == 3
    joined: dict[str, bytes] = {}
    for folder in folders:
        pieces = sorted(folder.glob("*.bin"))
        assert sum(p.stat().st_size for p in pieces) <= 100_000
        for line in (folder / "install.sh").read_text().splitlines():
            if line.startswith("cat "):
                piece, whole = line.split('"')[1].replace("$here", str(folder)), Path(line.split('"')[3]).name
                joined[whole] = joined.get(whole, b"") + Path(piece).read_bytes()
    assert joined == {"big.whl": big.read_bytes(), "small.whl": small.read_bytes()}
    assert "pip install" in (folders[-1] / "install.sh").read_text()
    assert "pip install" not in (folders[0] / "install.sh").read_text()
