"""Code shared by services that has no transport in it."""
