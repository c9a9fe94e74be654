"""Certificates made with the shipped deploy/make-certs.sh."""
from __future__ import annotations

import os
import subprocess

from tests.support.paths import DEPLOY


def make_certs(dest: str, *args: str) -> str:
    """A CA and certificates in ``dest`` (``args``: the names, or make-certs.sh's options); ``dest``."""
    subprocess.run(["bash", os.path.join(DEPLOY, "make-certs.sh"), dest, *args], check=True, capture_output=True,
                   timeout=60)
    return dest
