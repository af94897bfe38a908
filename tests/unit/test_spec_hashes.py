"""Every spec the in-tree suite files resolve to keeps its hash: run directories, whose spec.json carries it, go
on resuming and being skipped when done. tests/data/spec_hashes.json holds the hash of every task × variant ×
preset of every in-tree spec file; a change that means to alter a spec rewrites it with
``python tests/unit/test_spec_hashes.py`` (and says so in its commit)."""

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "data" / "spec_hashes.json"
SPEC_FILES = sorted(
    [p for p in (REPO / "plugins").glob("*/*.toml")]
    + [REPO / "tests" / "fake" / "fake.toml", REPO / "tests" / "chain_plugin" / "qdffdt_chain" / "chain.toml",
       REPO / "examples" / "corridor_plugin" / "qdffdt_corridor" / "corridor.toml"])


def current_hashes() -> dict[str, str]:
    from qdffdt_bench.specs.loader import load_suite_file, resolve_spec
    from qdffdt_bench.specs.variants import all_structures

    out = {}
    for path in SPEC_FILES:
        sf = load_suite_file(path)
        for task in sf.tasks:
            for name, (structure, forced) in all_structures().items():
                for preset in sf.presets:
                    key = f"{path.relative_to(REPO)}:{task}:{name}:{preset}"
                    out[key] = resolve_spec(path, task, structure, preset, None, forced).hash()
    return out


def test_every_in_tree_spec_keeps_its_hash():
    want = json.loads(FIXTURE.read_text())
    got = current_hashes()
    assert sorted(got) == sorted(want)
    changed = [k for k in want if got[k] != want[k]]
    assert not changed, f"{len(changed)} specs changed their hash, e.g. {changed[:3]}"


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    FIXTURE.write_text(json.dumps(current_hashes(), indent=0, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE}")
