"""Print pip constraints that pin every runtime dependency of pyproject.toml to its
floor (`name>=X` becomes `name==X`; jaxlib follows jax), for `.ci/run`'s floors venv.

Run: `python .ci/floors.py > floors.txt`.
"""

import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def floors() -> list[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    out = []
    for dep in deps["dependencies"]:
        # `name>=X`, optionally followed by exclusions `,!=Y` (which the floor obeys)
        m = re.fullmatch(
            r"([A-Za-z0-9_.-]+)\s*>=\s*([0-9][0-9A-Za-z.]*)((?:\s*,\s*!=\s*[0-9][0-9A-Za-z.]*)*)",
            dep.strip(),
        )
        if m is None:
            sys.exit(f"floors.py: {dep!r} has no plain `>=` floor")
        name, version, _excluded = m.groups()
        out.append(f"{name}=={version}")
        if name == "jax":
            out.append(f"jaxlib=={version}")
    return out


if __name__ == "__main__":
    print("\n".join(floors()))
