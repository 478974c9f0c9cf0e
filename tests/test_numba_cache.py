"""numba's cache folder follows the text of every kernel module, not only the kernel's own."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import biosteer
from biosteer.neighbours import numba_cache


def package_copy(tmp_path: Path) -> Path:
    root = tmp_path / "biosteer"
    shutil.copytree(Path(biosteer.__file__).parent, root,
                    ignore=shutil.ignore_patterns("__pycache__"))
    return root


def test_kernel_key_changes_with_any_kernel_module_and_only_those(tmp_path: Path) -> None:
    root = package_copy(tmp_path)
    key = numba_cache.kernel_key(root)
    assert key == numba_cache.kernel_key(Path(biosteer.__file__).parent)
    assert len(key) == 16
    # a module without kernels: same folder, no recompilation
    cli = root / "cli" / "__init__.py"
    cli.write_text(cli.read_text() + "\n# a comment\n")
    assert numba_cache.kernel_key(root) == key
    # the grid search alone, which large_kernels compiles into its own kernels
    grid = root / "neighbours" / "grid_kernels.py"
    grid.write_text(grid.read_text() + "\n# a comment\n")
    edited = numba_cache.kernel_key(root)
    assert edited != key
    (root / "simulate" / "large_list_kernels.py").rename(root / "simulate" / "moved.py")
    assert numba_cache.kernel_key(root) not in (key, edited)


def run_child(tmp_path: Path, extra: dict[str, str]) -> str:
    """In a fresh process (numba's configuration is process-wide): compile and run one small
    kernel, print numba's cache folder and the key; returns the output."""
    env = {"XDG_CACHE_HOME": str(tmp_path), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path),
           **extra}
    code = ("import numpy as np\n"
            "from biosteer.neighbours import groups_kernels as g\n"
            "from biosteer.neighbours import numba_cache\n"
            "import numba.core.config\n"
            "chosen = np.array([[1], [0], [-1]])\n"
            "group = np.empty(3, dtype=np.int64)\n"
            "g.label_groups(chosen, np.empty(0, dtype=np.int64), np.arange(3), group)\n"
            "assert list(group) == [0, 0, 1], group\n"
            "print(numba.core.config.CACHE_DIR, numba_cache.kernel_key())\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300, check=True)
    return out.stdout.split("\n")[-2]


def test_a_fresh_process_caches_the_kernels_in_the_key_folder(tmp_path: Path) -> None:
    """A real numba compile in a child process without NUMBA_CACHE_DIR: numba's cache is the
    key folder under XDG_CACHE_HOME, and the index of the kernel is written there."""
    folder, key = run_child(tmp_path, {}).split()
    assert Path(folder) == tmp_path / "biosteer" / "numba" / key
    assert key == numba_cache.kernel_key()
    index = list(Path(folder).rglob("*.nbi"))
    assert any("groups_kernels.label_groups" in p.name for p in index)


def test_a_cache_folder_the_user_chose_is_kept(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    folder, _ = run_child(tmp_path, {"NUMBA_CACHE_DIR": str(mine)}).split()
    assert Path(folder) == mine
    assert any("groups_kernels.label_groups" in p.name for p in mine.rglob("*.nbi"))
    assert not (tmp_path / "biosteer").exists()


def test_an_unwritable_cache_home_caches_in_the_temporary_folder(tmp_path: Path) -> None:
    """Containers and cluster nodes often mount the home read-only: the kernels are then
    cached under the temporary folder (per user), and the run goes on. (The cache home is a
    file here: a read-only folder would not stop root.)"""
    blocked = tmp_path / "blocked"
    blocked.write_text("not a folder")
    temp = tmp_path / "tmp"
    temp.mkdir()
    folder, key = run_child(blocked, {"TMPDIR": str(temp)}).split()
    assert Path(folder) == temp / f"biosteer-numba-{os.getuid()}" / key
    assert any("groups_kernels.label_groups" in p.name for p in Path(folder).rglob("*.nbi"))


def test_prune_keeps_the_recent_key_folders_and_deletes_the_idle_rest(tmp_path: Path) -> None:
    import time

    now = time.time()
    keys = [f"{i:016x}" for i in range(12)]
    for age, key in enumerate(keys):  # folder i last used i days ago
        (tmp_path / key).mkdir()
        (tmp_path / key / "kernel.nbi").write_bytes(b"x")
        os.utime(tmp_path / key, (now - age * 86400 - 60, now - age * 86400 - 60))
    (tmp_path / "notes").mkdir()  # not a key folder: never touched
    os.utime(tmp_path / "notes", (now - 30 * 86400, now - 30 * 86400))
    current = tmp_path / keys[11]  # the oldest, in use again
    gone = numba_cache.prune(current, keep=4, idle_s=86400)
    # kept: the one in use, the 3 most recently used others (0: used a minute ago, 1, 2);
    # deleted: the rest, all idle for more than a day
    assert sorted(p.name for p in gone) == keys[3:11]
    assert sorted(p.name for p in tmp_path.iterdir()) == [*keys[:3], keys[11], "notes"]
    # folders used within the day are kept even beyond ``keep``
    assert numba_cache.prune(tmp_path / keys[1], keep=1, idle_s=86400) == [
        tmp_path / keys[2]]
    assert (tmp_path / keys[0]).is_dir()
