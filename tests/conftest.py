"""Test configuration: Hypothesis runs derandomized, so CI is repeatable
(set HYPOTHESIS_PROFILE=explore to search with fresh random examples)."""
import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
