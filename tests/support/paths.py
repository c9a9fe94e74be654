"""Paths in the checkout, for tests in any folder below tests/."""
from __future__ import annotations

import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCENARIO_DIR = os.path.join(ROOT, "sim", "scenarios")
CLASS1 = os.path.join(SCENARIO_DIR, "class1_single.yaml")
DEPLOY = os.path.join(ROOT, "deploy")
