"""Coverage-guided fuzzing of the wire decoder with atheris (libFuzzer).

Run longer by hand::

    .venv/bin/python tests/test_wire_atheris.py -runs=1000000
    .venv/bin/python tests/test_wire_atheris.py -max_total_time=600

The harness feeds arbitrary bytes (half the time with a valid CRC appended, so
the parser behind the CRC is reached) to :func:`shoal.io.wire.decode` under a
4-robot and a 20-robot layout, with and without a key.  Only
:class:`~shoal.errors.DecodeError` (and its subclasses) may come out, and any
frame that decodes must re-encode to the same bytes.  The pytest test below
runs a short campaign in a subprocess and is skipped where atheris is not
installed (it is not a dependency of shoal).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

KEY = b"shoal-test-swarm-key-0123456789!"


def _one_input(data: bytes) -> None:
    from shoal.errors import DecodeError
    from shoal.io.wire import WireLayout, crc16, decode, encode

    if not data:
        return
    lay = WireLayout.tdma(4, 8.0) if data[0] & 1 else WireLayout.tdma(20, 64.0)
    key = KEY if data[0] & 2 else None
    frame = data[1:]
    if data[0] & 4:
        frame = frame + crc16(frame).to_bytes(2, "big")
    now = float(int.from_bytes(data[1:3] or b"\0", "big"))
    try:
        hb = decode(frame, lay, key=key, now=now)
    except DecodeError:
        return
    if encode(hb, lay, key=key) != frame:
        raise AssertionError(f"decoded frame {frame.hex()} re-encodes differently")


def main(argv: list[str]) -> None:
    import atheris

    import shoal  # noqa: F401  (numpy and the rest of shoal load uninstrumented: fast start)

    sys.modules.pop("shoal.io.wire", None)
    with atheris.instrument_imports(include=["shoal.io.wire"]):
        import shoal.io.wire  # noqa: F401
    atheris.Setup(argv, _one_input)
    atheris.Fuzz()


def test_atheris_short_campaign(tmp_path):
    pytest.importorskip("atheris")
    runs = os.environ.get("SHOAL_FUZZ_RUNS", "2000")
    proc = subprocess.run([sys.executable, __file__, f"-runs={runs}", "-seed=1"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Done" in proc.stderr


if __name__ == "__main__":
    main(sys.argv)
