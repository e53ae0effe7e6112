"""The compile cache (recon_env.sim.kernels.compile): a directory is used only if nobody else can
write into it or replace it, and a cache file that cannot be read is a miss, never an error.

numba unpickles its cache files, so a planted index file is code: every refusal below is
checked to leave the planted files unread, and the end-to-end test checks that a planted
index whose unpickling would write a marker file is not executed (and, as a control, that it
would be if its directory were trusted)."""

import hashlib
import os
import pickle
import shutil
import stat
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numba
import numpy as np
import pytest

from recon_env.sim.kernels import compile as kc

ROOT = Path(__file__).resolve().parents[1]
ROOT_ONLY = pytest.mark.skipif(
    not hasattr(os, "getuid") or os.getuid() != 0, reason="chown to another uid needs root"
)
OTHER_UID = 65534  # nobody


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.lstat(path).st_mode)


@pytest.fixture
def fake_install(tmp_path, monkeypatch):
    """A package folder whose __pycache__ cannot be made (a file in its place: root ignores
    permission bits), a cache home that cannot be made either, and a private temporary
    directory as the last candidate; returns (package dir, temp dir, the tag)."""
    package = tmp_path / "site" / "recon_env" / "sim" / "kernels"
    package.mkdir(parents=True)
    (package / "__pycache__").write_text("")
    (tmp_path / "home").write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home" / "cache"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    tmp = tmp_path / "tmp"
    tmp.mkdir(mode=0o700)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    return package, tmp, kc._tag(package)


def _plant(directory: Path) -> Path:
    """A (harmless) planted index file in ``directory``, to check that it is left alone."""
    directory.mkdir(parents=True, exist_ok=True)
    planted = directory / "compile.graph_index-1.py311.nbi"
    planted.write_bytes(b"planted")
    return planted


def test_the_temporary_candidate_is_created_private(fake_install):
    package, tmp, tag = fake_install
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a fallback that works is not worth a warning
        path = kc.choose_cache_dir(package, warn=True)
    assert path == tmp / f"recon-env-{kc._user_name()}" / tag, kc.CACHE_REFUSED
    assert _mode(path) == 0o700 and _mode(path.parent) == 0o700
    # a second process finds its own directories and uses them again
    assert kc.choose_cache_dir(package, warn=True) == path


@pytest.mark.parametrize("level", ["user", "tag"])
def test_a_world_writable_directory_is_refused(fake_install, level):
    """Made beforehand with mode 0777 (the user's folder, or the tag folder below it)."""
    package, tmp, tag = fake_install
    user_dir = tmp / f"recon-env-{kc._user_name()}"
    target = user_dir if level == "user" else user_dir / tag
    target.mkdir(parents=True, mode=0o700)
    target.chmod(0o777)
    planted = _plant(user_dir / tag)
    with pytest.warns(RuntimeWarning, match="writable by group or others") as record:
        assert kc.choose_cache_dir(package, warn=True) is None
    assert str(target) in str(record[0].message)
    assert planted.read_bytes() == b"planted"
    assert _mode(target) == 0o777  # not repaired behind the user's back either


@ROOT_ONLY
@pytest.mark.parametrize("level", ["user", "tag"])
def test_a_directory_owned_by_another_user_is_refused(fake_install, level):
    package, tmp, tag = fake_install
    user_dir = tmp / f"recon-env-{kc._user_name()}"
    (user_dir / tag).mkdir(parents=True, mode=0o700)
    target = user_dir if level == "user" else user_dir / tag
    os.chown(target, OTHER_UID, OTHER_UID)  # mode 0700: only the mode is right
    with pytest.warns(RuntimeWarning, match=f"owned by uid {OTHER_UID}"):
        assert kc.choose_cache_dir(package, warn=True) is None


@pytest.mark.parametrize("level", ["user", "tag"])
def test_a_symbolic_link_in_place_of_the_directory_is_refused(fake_install, tmp_path, level):
    """Even to a directory that is private and the user's own."""
    package, tmp, tag = fake_install
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / tag).mkdir(parents=True, mode=0o700)
    elsewhere.chmod(0o700)
    planted = _plant(elsewhere / tag)
    (elsewhere / tag).chmod(0o700)
    user_dir = tmp / f"recon-env-{kc._user_name()}"
    if level == "user":
        user_dir.symlink_to(elsewhere, target_is_directory=True)
    else:
        user_dir.mkdir(mode=0o700)
        (user_dir / tag).symlink_to(elsewhere / tag, target_is_directory=True)
    with pytest.warns(RuntimeWarning, match="symbolic link"):
        assert kc.choose_cache_dir(package, warn=True) is None
    assert planted.read_bytes() == b"planted"


def test_a_parent_made_group_writable_after_creation_is_refused(fake_install):
    """recon-env made the folder (0700); someone later opened it to the group: every
    component is checked on every use, not only when it is created."""
    package, _, _ = fake_install
    path = kc.choose_cache_dir(package, warn=False)
    assert path is not None
    path.parent.chmod(0o770)
    with pytest.warns(RuntimeWarning, match="writable by group or others"):
        assert kc.choose_cache_dir(package, warn=True) is None
    path.parent.chmod(0o700)
    assert kc.choose_cache_dir(package, warn=True) == path


def test_an_unsafe_candidate_falls_through_to_a_safe_one(fake_install, tmp_path, monkeypatch):
    """A cache home whose recon-env folder was opened to everyone is skipped (the reason
    recorded) and the private temporary folder is used instead, without a warning."""
    package, tmp, tag = fake_install
    home = tmp_path / "cachehome"
    (home / "recon-env").mkdir(parents=True)
    (home / "recon-env").chmod(0o777)
    monkeypatch.setenv("XDG_CACHE_HOME", str(home))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = kc.choose_cache_dir(package, warn=True)
    assert path == tmp / f"recon-env-{kc._user_name()}" / tag
    assert "writable by group or others" in kc.CACHE_REFUSED[str(home / "recon-env" / tag)]


def test_the_root_of_a_candidate_must_keep_others_out(tmp_path):
    """A root writable by others is accepted only with the sticky bit (as /tmp), because
    otherwise they could rename recon-env's private folder and put theirs in its place."""
    root = tmp_path / "shared"
    root.mkdir()
    root.chmod(0o777)
    with pytest.raises(kc.UnsafeCacheDir, match="sticky"):
        kc.secure_dir(root, ("recon-env-x", "tag"))
    assert not (root / "recon-env-x").exists()  # nothing made in it
    root.chmod(0o1777)
    path = kc.secure_dir(root, ("recon-env-x", "tag"))
    assert _mode(path) == 0o700 and _mode(path.parent) == 0o700


@ROOT_ONLY
def test_a_root_owned_by_another_user_is_refused(tmp_path):
    root = tmp_path / "theirs"
    root.mkdir(mode=0o755)
    os.chown(root, OTHER_UID, OTHER_UID)
    with pytest.raises(kc.UnsafeCacheDir, match=f"owned by uid {OTHER_UID}"):
        kc.secure_dir(root, ("recon-env",))


def test_missing_roots_are_created_private_component_by_component(tmp_path):
    """A NUMBA_CACHE_DIR (or cache home) that does not exist yet: each folder made is 0700
    (os.makedirs would give the intermediate ones the umask's mode)."""
    path = kc.secure_dir(tmp_path / "a" / "b", ("c",))
    for p in (tmp_path / "a", tmp_path / "a" / "b", path):
        assert _mode(p) == 0o700, p
    with pytest.raises(FileNotFoundError):
        kc.secure_dir(tmp_path / "nope", ("c",), create_root=False)


def test_numba_cache_dir_is_checked_and_refused_with_one_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    package = tmp_path / "pkg"
    package.mkdir()
    path = kc.choose_cache_dir(package, warn=True)
    assert path == tmp_path / "numba" / f"recon_env_kernels_{kc._tag(package)}"
    assert _mode(path) == 0o700
    path.chmod(0o775)
    with pytest.warns(RuntimeWarning, match="not cached") as record:
        assert kc.choose_cache_dir(package, warn=True) is None  # the only candidate then
    assert len(record) == 1 and str(path) in str(record[0].message)
    # a file in the way is not an attack, but NUMBA_CACHE_DIR asked for a cache: warned
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "file"))
    (tmp_path / "file").write_text("")
    with pytest.warns(RuntimeWarning, match="not a directory"):
        assert kc.choose_cache_dir(package, warn=True) is None


# ---------------------------------------------------------------- end to end: a planted index
class _Payload:
    """Unpickling this writes a marker file (what a planted index could do)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('executed')",))


def _run_in_copy(site: Path, env: dict, code: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    full.update(env, PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1")
    return subprocess.run(
        [sys.executable, "-c", code], env=full, capture_output=True, text=True, timeout=600,
        cwd=site,
    )  # fmt: skip


@pytest.mark.slow
def test_a_planted_index_in_a_foreign_temp_directory_is_never_unpickled(tmp_path):
    """The attack: another user pre-creates <tmp>/recon-env-<uid>/<tag> world-writable with
    an index file for a kernel. A read-only install (no __pycache__, no cache home) falls back
    to the temporary directory, refuses it, warns, and runs uncached: the payload does not
    run. Control: the same planted file in a directory that passes the rules is read by numba
    (the marker appears), so the refusal is what kept it out."""
    import recon_env

    site = tmp_path / "site"
    shutil.copytree(
        Path(recon_env.__file__).parent, site / "recon_env",
        ignore=shutil.ignore_patterns("__pycache__"),
    )  # fmt: skip
    kernels = (site / "recon_env" / "sim" / "kernels").resolve()
    (kernels / "__pycache__").write_text("")
    (tmp_path / "home").write_text("")
    tmp = tmp_path / "tmp"
    tmp.mkdir(mode=0o1777)
    tmp.chmod(0o1777)
    victim = tmp / f"recon-env-{kc._user_name()}" / kc._tag(kernels)
    victim.mkdir(parents=True)
    for p in (victim.parent, victim):
        p.chmod(0o777)
    marker = tmp_path / "marker"
    lineno = kc.graph_index.py_func.__code__.co_firstlineno
    py = f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"
    (victim / f"compile.graph_index-{lineno}.{py}.nbi").write_bytes(
        pickle.dumps(_Payload(str(marker)))
    )
    env = {"HOME": str(tmp_path / "home"), "XDG_CACHE_HOME": str(tmp_path / "home" / "c")}
    env["TMPDIR"] = str(tmp)
    code = (
        "import recon_env.sim.kernels.compile as c\n"
        "assert c.graph_index(3, 2) == 3\n"
        "print(c.CACHE_DIR)\n"
    )
    out = _run_in_copy(site, env, code)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["None"], out.stdout  # the copy, uncached
    assert "not cached" in out.stderr and str(victim.parent) in out.stderr
    assert not marker.exists()
    # control: the same file, its folders made private: numba reads it, and the payload runs
    for p in (victim.parent, victim):
        p.chmod(0o700)
    out = _run_in_copy(site, env, code)
    assert marker.exists(), out.stderr[-3000:]


# ---------------------------------------------------------------- unreadable cache files
_PROBE_SOURCE = """
import numpy as np

def cache_probe(x):
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i] * x[i]
    return s
"""


def _fresh_dispatcher(source_file: Path):
    """A new dispatcher of one function of a module inside the package's namespace (so the
    package's locator and cache handle it), compiled on its first call."""
    ns = {"__name__": "recon_env.sim.kernels.cache_probe"}
    exec(compile(_PROBE_SOURCE, str(source_file), "exec"), ns)
    return kc.njit(cache=True, nogil=True)(ns["cache_probe"])


def _wrong_type_pickles(stamp) -> dict[str, bytes]:
    version = pickle.dumps(numba.__version__)
    return {
        "version-then-a-string": version + pickle.dumps("not a (stamp, index) pair"),
        "version-then-a-list": version + pickle.dumps((stamp, ["not", "a", "dict"])),
        "version-then-a-triple": version + pickle.dumps((1, 2, 3)),
        "an-array-as-version": pickle.dumps(np.arange(3)) + pickle.dumps((stamp, {})),
        "a-dict": pickle.dumps({"a": 1}),
    }


CORRUPTIONS = [
    "empty", "few-bytes", "truncated", "garbage", "version-then-a-string",
    "version-then-a-list", "version-then-a-triple", "an-array-as-version", "a-dict",
    "data-truncated", "data-garbage", "data-wrong-type",
]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_an_unreadable_cache_file_is_a_miss_and_is_overwritten(tmp_path, monkeypatch, corruption):
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    monkeypatch.setattr(kc, "CACHE_DIR", cache)
    x = np.arange(5.0)
    first = _fresh_dispatcher(tmp_path / "cache_probe.py")
    assert first(x) == 30.0
    (index,) = cache.glob("*.nbi")
    (data,) = cache.glob("*.nbc")
    valid = index.read_bytes()
    stamp = kc._KernelCacheLocator.get_source_stamp(None)
    if corruption.startswith("data-"):
        target, content = (
            data,
            {
                "data-truncated": data.read_bytes()[:10],
                "data-garbage": b"\x80\x05garbage" * 7,
                "data-wrong-type": pickle.dumps({"not": "a compile result"}),
            }[corruption],
        )
    else:
        target, content = index, {
            "empty": b"", "few-bytes": b"\x80\x04", "truncated": valid[: len(valid) // 2],
            "garbage": b"\x00\xffnot a pickle\x13" * 9, **_wrong_type_pickles(stamp),
        }[corruption]  # fmt: skip
    target.write_bytes(content)
    second = _fresh_dispatcher(tmp_path / "cache_probe.py")
    assert second(x) == 30.0  # compiled again, no EOFError / UnpicklingError
    assert sum(second.stats.cache_misses.values()) == 1
    third = _fresh_dispatcher(tmp_path / "cache_probe.py")
    assert third(x) == 30.0
    assert sum(third.stats.cache_hits.values()) == 1  # the file was overwritten, readable


@pytest.mark.slow
def test_a_corrupt_index_of_a_real_kernel_does_not_break_later_processes(tmp_path):
    """Every later process used to die with EOFError until the user deleted the file."""
    code = (
        "import recon_env.sim.kernels.compile as c\n"
        "assert c.graph_index(3, 2) == 3\n"
        "print(sum(c.graph_index.stats.cache_hits.values()))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(NUMBA_CACHE_DIR=str(tmp_path), PYTHONPATH=str(ROOT))
    env["RECON_ENV_COMPILE_AHEAD"] = "0"  # no helper process writing the cache meanwhile

    def run() -> str:
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
        )
        assert out.returncode == 0, out.stderr[-3000:]
        return out.stdout.strip()

    assert run() == "0"
    (index,) = tmp_path.glob("recon_env_kernels_*/compile.graph_index-*.nbi")
    index.write_bytes(index.read_bytes()[:7])  # an interrupted write
    assert run() == "0"  # a miss: compiled again
    assert run() == "1"  # and the index rewritten: a hit
    digest = hashlib.sha256(index.read_bytes()).hexdigest()
    assert run() == "1" and hashlib.sha256(index.read_bytes()).hexdigest() == digest
