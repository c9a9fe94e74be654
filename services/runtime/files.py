"""Reading the files a user hands to qnav (scenarios, parameters), so that
no file can hang or swell the program.

* :func:`read_text` reads at most :data:`MAX_FILE_BYTES` (1 MiB; the
  shipped scenarios are about 2 KB) from a regular file, and refuses a
  bigger one, a directory, a device or a pipe before reading it.
* :func:`compose_yaml` first walks the YAML's events (with libyaml where
  PyYAML has it, tens of times faster than the pure-Python parser) and
  refuses aliases (``*name``: a 342-byte file of nested aliases expands to
  billions of nodes), more than :data:`MAX_YAML_NODES` nodes or nesting
  deeper than :data:`MAX_YAML_DEPTH`, at the first one, with its line; only
  then does it build the node tree.  A valid scenario has a few hundred
  nodes and a depth of four.

Every refusal is a :class:`FileProblem` with the reason and, where known,
the 1-based line; callers turn it into their own ``file:line: reason`` error.
"""
from __future__ import annotations

import os
import stat

import yaml

MAX_FILE_BYTES = 1 << 20
MAX_YAML_NODES = 20_000
MAX_YAML_DEPTH = 32

# libyaml's parser when PyYAML was built with it (the same events and marks as the pure-Python one)
SafeLoaderBase = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class FileProblem(Exception):
    """A file refused before its content is looked at: ``reason`` and ``line`` (1-based or None)."""

    def __init__(self, reason: str, line: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.line = line


def _size(n: int) -> str:
    return f"{n / (1 << 20):.1f} MiB" if n >= 1 << 20 else f"{n} bytes"


def read_text(path: str | os.PathLike, limit: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes.  Raises
    :class:`FileProblem` for a missing or unreadable file, one that is not a
    regular file, a bigger one and one that is not UTF-8."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise FileProblem(f"cannot read the file: {e.strerror or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise FileProblem("is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise FileProblem("is not a regular file (a device, a pipe or a socket)")
    if st.st_size > limit:
        raise FileProblem(f"the file is {_size(st.st_size)}, more than the limit of {_size(limit)}")
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as e:
        raise FileProblem(f"cannot read the file: {e.strerror or e}") from None
    if len(data) > limit:  # it grew since stat
        raise FileProblem(f"the file is more than the limit of {_size(limit)}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise FileProblem(f"not UTF-8 text (byte {e.start})", line) from None


def check_yaml_events(text: str, max_nodes: int = MAX_YAML_NODES, max_depth: int = MAX_YAML_DEPTH) -> None:
    """Walk the YAML's events and refuse an alias, too many nodes or too deep a
    nesting (:class:`FileProblem`).  A syntax error ends the walk quietly: the
    loader that builds the document reports it."""
    loader = SafeLoaderBase(text)
    nodes = depth = 0
    try:
        while loader.check_event():
            ev = loader.get_event()
            if isinstance(ev, yaml.AliasEvent):
                raise FileProblem(f"YAML aliases (*{ev.anchor}) are not allowed: write the value out",
                                  ev.start_mark.line + 1 if ev.start_mark else None)
            if isinstance(ev, (yaml.ScalarEvent, yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                nodes += 1
                if nodes > max_nodes:
                    raise FileProblem(f"more than {max_nodes} YAML nodes (values, lists and mappings)",
                                      ev.start_mark.line + 1 if ev.start_mark else None)
            if isinstance(ev, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                depth += 1
                if depth > max_depth:
                    raise FileProblem(f"YAML nested more than {max_depth} deep",
                                      ev.start_mark.line + 1 if ev.start_mark else None)
            elif isinstance(ev, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                depth -= 1
    except yaml.YAMLError:
        return
    finally:
        loader.dispose()


def compose_yaml(text: str, loader_cls: type = SafeLoaderBase):
    """The single YAML document's node tree (None for an empty one), built by
    ``loader_cls`` once :func:`check_yaml_events` has passed; its syntax
    errors (``yaml.MarkedYAMLError``) reach the caller.  Returns ``(loader,
    node)``: construct with the loader, then ``loader.dispose()``."""
    check_yaml_events(text)
    loader = loader_cls(text)
    try:
        return loader, loader.get_single_node()
    except BaseException:
        loader.dispose()
        raise


def load_yaml(text: str, loader_cls: type = SafeLoaderBase):
    """The single YAML document's data, after the same checks."""
    loader, node = compose_yaml(text, loader_cls)
    try:
        return None if node is None else loader.construct_document(node)
    finally:
        loader.dispose()
