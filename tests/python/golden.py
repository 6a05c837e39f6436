"""Golden vectors for the project's own fixture DBCs (tests/fixtures/dbc),
made by cantools in the test run, in the corpus' format (see
../shared/dbc-corpus/README.md): random payloads, cantools' physical values
(value tables not applied) and cantools' encoding of them.

    python tests/python/golden.py OUT_DIR   # writes OUT_DIR/NAME.dbc.json
"""
import json
import math
import pathlib
import random
import sys

import cantools

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "dbc"
FRAMES_PER_MESSAGE = 60


def vectors(path, rnd):
    db = cantools.database.load_file(str(path), strict=True)
    frames = []
    for m in db.messages:
        made = 0
        for _ in range(20 * FRAMES_PER_MESSAGE):
            if made == FRAMES_PER_MESSAGE:
                break
            data = bytes(rnd.randrange(256) for _ in range(m.length))
            decoded = m.decode(data, decode_choices=False, scaling=True)
            if any(isinstance(v, float) and not math.isfinite(v) for v in decoded.values()):
                continue  # JSON has no NaN or infinity
            encoded = m.encode(decoded, scaling=True, padding=False, strict=False)
            frames.append({
                "message": m.name,
                "id": m.frame_id,
                "extended": m.is_extended_frame,
                "fd": m.is_fd,
                "data": data.hex().upper(),
                "decoded": decoded,
                "encoded": encoded.hex().upper(),
            })
            made += 1
        assert made == FRAMES_PER_MESSAGE, f"{path.name}: {m.name}: only {made} finite frames"
    return {"dbc": path.name, "generator": f"cantools {cantools.__version__}", "frames": frames}


def main(out):
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rnd = random.Random(20261216)
    n = 0
    for path in sorted(FIXTURES.glob("*.dbc")):
        v = vectors(path, rnd)
        (out / f"{path.name}.json").write_text(json.dumps(v, indent=1))
        n += len(v["frames"])
    print(f"golden vectors: {n} frames of {len(list(FIXTURES.glob('*.dbc')))} fixture DBCs by cantools {cantools.__version__} in {out}")


if __name__ == "__main__":
    main(sys.argv[1])
