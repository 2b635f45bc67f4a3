"""The ``motioncapture`` client in a process of its own (run by :class:`MocapSource`).

``motioncapture.connect`` and ``waitForNextFrame`` hold Python's global interpreter lock while
they wait, with no time limit: a server that is unreachable, or stops sending, would freeze
the whole host (its Ctrl-C, its heartbeats, the disarm). In this process they can block as
they like; the host reads its lines with a timeout and stops it.

Run as a script (``python mocap_worker.py SYSTEM CONFIG_JSON SUBJECT``; it imports nothing of
the ``omniadrc`` package). Output, one line each, on stdout:

* ``ready`` once connected;
* ``frame T X Y QW QX QY QZ`` per frame with the subject (``T``: ``time.monotonic()``, the
  host's clock; metres), ``occluded T`` without it, or with non-finite values;
* ``error MESSAGE`` (then exit status 1) when the library raises.

It ends when its parent does (``PR_SET_PDEATHSIG``, set by the parent's ``setpriv`` prefix
when available) or when writing to its stdout fails (the parent closed the pipe).
"""

from __future__ import annotations

import json
import math
import sys
import time


def main(argv: list[str]) -> int:
    system, config, subject = argv[0], json.loads(argv[1]), argv[2]
    out = sys.stdout
    try:
        import motioncapture

        mocap = motioncapture.connect(system, config)
    except Exception as exc:  # noqa: BLE001 - any failure of the library is reported as is
        out.write(f"error {type(exc).__name__}: {' '.join(str(exc).split())}\n")
        out.flush()
        return 1
    out.write("ready\n")
    out.flush()
    try:
        while True:
            mocap.waitForNextFrame()
            t = time.monotonic()
            body = mocap.rigidBodies.get(subject)
            if body is None:
                out.write(f"occluded {t!r}\n")
            else:
                p, q = body.position, body.rotation
                values = (float(p[0]), float(p[1]), float(q.w), float(q.x), float(q.y),
                          float(q.z))
                if all(math.isfinite(v) for v in values):
                    out.write("frame " + " ".join(repr(v) for v in (t, *values)) + "\n")
                else:
                    out.write(f"occluded {t!r}\n")
            out.flush()
    except BrokenPipeError:
        return 0
    except Exception as exc:  # noqa: BLE001
        try:
            out.write(f"error {type(exc).__name__}: {' '.join(str(exc).split())}\n")
            out.flush()
        except BrokenPipeError:
            pass
        return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
