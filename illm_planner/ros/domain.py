"""A ROS domain of its own for a test or benchmark run on this host.

``1 + pid % 100`` let two runs that happen to share a pid residue see each
other's nodes (one run's test received another's maps). Here a run claims a
domain id by holding an exclusive lock on a file named after it; the lock
goes with the process, so a crashed run frees its id. Child processes
(nodes started by a test) inherit the id through the environment and share
the run's domain, as they should. No rclpy import: this runs before
``rclpy.init``.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import Optional

__all__ = ["claim_domain_id", "DOMAIN_IDS"]

#: Domain ids handed out (0 is the default every stray node uses; Fast DDS allows up to 232).
DOMAIN_IDS = range(1, 201)

_held = []  # open lock files: the claim lasts as long as the process


def claim_domain_id(lock_dir: Optional[Path] = None) -> int:
    """Set ``ROS_DOMAIN_ID`` (unless already set) to an id no other run on this host holds, and return it.

    Parameters
    ----------
    lock_dir : Path, optional
        Where the lock files live (default: the system's temporary directory).

    Raises
    ------
    RuntimeError
        When every id in :data:`DOMAIN_IDS` is held.
    """
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"])
    where = Path(lock_dir or tempfile.gettempdir())
    ids = list(DOMAIN_IDS)
    first = os.getpid() % len(ids)  # start at different ids, so runs rarely try the same lock
    for domain in ids[first:] + ids[:first]:
        fh = open(where / f"illm_planner_ros_domain_{domain}.lock", "a")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _held.append(fh)
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        return domain
    raise RuntimeError(f"every ROS domain id in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} is held by another run")
