"""Reading what a user hands us, defensively: config files, reference tables, YAML text.

* ``read_file(path, what, limit)``: regular files only (a FIFO would block forever, a device
  such as /dev/zero never ends), checked with ``stat`` before anything is opened, and at most
  ``limit`` bytes;
* ``load_yaml(text, source)``: a bounded YAML loader.  It composes the node graph first and
  refuses, with one line, what a config never needs: non-name keys (``? [a, b]``, ``1:``,
  ``yes:``), an alias inside itself, nesting deeper than ``MAX_DEPTH``, more than
  ``MAX_NODES`` nodes once aliases are expanded (an "alias bomb"), integers with more than
  ``MAX_INT_DIGITS`` digits, and a key given twice.  Merge keys (``<<: *base``) work.

Every problem raises ``InputError`` (a ValueError) whose message is one short line;
``short(value)`` bounds any value quoted in a message.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import yaml

#: the largest config file read [bytes]
MAX_CONFIG_BYTES = 1 << 20
#: the largest reference table read [bytes]
MAX_TABLE_BYTES = 64 << 20
MAX_DEPTH = 32
MAX_NODES = 20000
MAX_INT_DIGITS = 30
#: the longest value quoted in a message [characters]
MAX_QUOTE = 60


class InputError(ValueError):
    """A file or text that cannot be read as asked: one line for the user."""


def short(value, limit: int = MAX_QUOTE) -> str:
    """repr(value), cut to ``limit`` characters (messages stay one short line)."""
    try:
        text = repr(value)
    except Exception:  # a recursive or odd object
        text = f"<{type(value).__name__}>"
    text = text.replace("\n", "\\n")
    return text if len(text) <= limit else text[: limit - 4] + " ..."


def read_file(path: Path, what: str, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; InputError otherwise."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except OSError as exc:
        raise InputError(f"{short(str(path))}: cannot read: {exc.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: is a directory, expected a {what}")
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if (
            stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)) else "a socket" if stat.S_ISSOCK(
            st.st_mode) else "not a regular file"
        raise InputError(f"{path}: is {kind}, expected a {what} (a regular file)")
    if st.st_size > limit:
        raise InputError(f"{path}: {st.st_size} bytes, larger than a {what} may be (allowed: <= {limit} bytes)")
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    if len(data) > limit:  # grew while we looked
        raise InputError(f"{path}: larger than a {what} may be (allowed: <= {limit} bytes)")
    return data


def decode(data: bytes, path: Path, what: str) -> str:
    """UTF-8 text (a leading byte-order mark is dropped); InputError if it is not text."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not UTF-8 text; expected a {what}") from None


# ---------------------------------------------------------------- YAML


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (YAML keeps the last);
    keys merged in with ``<<`` may be overridden by the mapping's own keys."""

    def construct_mapping(self, node, deep=False):
        seen: set = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = key_node.value
            if key in seen:
                raise InputError(f"{{source}}:{key_node.start_mark.line + 1}: {short(key)[1:-1]}: "
                                 "given twice (each key once)")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_STR, _INT, _MERGE = "tag:yaml.org,2002:str", "tag:yaml.org,2002:int", "tag:yaml.org,2002:merge"


def _check_graph(root, source: str) -> None:
    """Depth, size, self-reference, key and integer checks over the composed node graph."""
    count = 0
    # iterative walk: (node, depth, ids of the collection nodes on the path to it)
    stack = [(root, 0, frozenset())]
    while stack:
        node, depth, path = stack.pop()
        count += 1
        line = node.start_mark.line + 1
        if count > MAX_NODES:
            raise InputError(f"{source}: more than {MAX_NODES} values once aliases are expanded "
                             "(an alias bomb?); a config is a small mapping")
        if depth > MAX_DEPTH:
            raise InputError(f"{source}:{line}: nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, yaml.ScalarNode):
            if node.tag == _INT and len(node.value.lstrip("+-").replace("_", "")) > MAX_INT_DIGITS:
                raise InputError(f"{source}:{line}: integer with {len(node.value)} digits is too large "
                                 f"(allowed: at most {MAX_INT_DIGITS} digits)")
            continue
        if id(node) in path:
            raise InputError(f"{source}:{line}: an alias refers to a value that contains it (recursive alias)")
        inner = path | {id(node)}
        if isinstance(node, yaml.SequenceNode):
            stack.extend((child, depth + 1, inner) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                if key.tag == _MERGE:
                    stack.append((value, depth + 1, inner))
                    continue
                if not isinstance(key, yaml.ScalarNode) or key.tag != _STR:
                    shown = f"key {short(key.value)}" if isinstance(key, yaml.ScalarNode) else "a " + (
                        "list" if isinstance(key, yaml.SequenceNode) else "mapping") + " as a key"
                    raise InputError(f"{source}:{key.start_mark.line + 1}: {shown}: keys must be "
                                     "names (letters, digits, '_'); quote it if it is one")
                stack.append((value, depth + 1, inner))


def _line_map(root) -> dict[tuple, int]:
    """Each key path of the document -> its 1-based line (for messages)."""
    out: dict[tuple, int] = {}
    stack = [(root, ())]
    while stack:
        node, path = stack.pop()
        if isinstance(node, yaml.MappingNode) and len(path) < MAX_DEPTH:
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.tag != _MERGE:
                    p = path + (str(k.value),)
                    out.setdefault(p, k.start_mark.line + 1)
                    stack.append((v, p))
                elif k.tag == _MERGE:
                    stack.append((v, path))
    return out


def load_yaml(text: str, source: str) -> tuple[object, dict[tuple, int]]:
    """(document, {key path: line}) of a YAML text; InputError with one line on any problem."""
    try:
        loader = _Loader(text)
    except yaml.reader.ReaderError as exc:  # a control character (NUL, ...) in the text
        raise InputError(f"{source}: malformed YAML: {short(exc.reason)[1:-1]} (character "
                         f"{exc.character!r} at position {exc.position})") from None
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:
            raise InputError(f"{source}: nested deeper than {MAX_DEPTH} levels") from None
        if node is None:
            return None, {}
        _check_graph(node, source)
        try:
            doc = loader.construct_document(node)
        except InputError as exc:
            raise InputError(str(exc).replace("{source}", source)) from None
        except (ValueError, OverflowError) as exc:  # e.g. a malformed timestamp or number
            raise InputError(f"{source}: malformed YAML value ({short(str(exc))[1:-1]})") from None
        return doc, _line_map(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark else source
        problem = getattr(exc, "problem", None) or "malformed YAML"
        raise InputError(f"{where}: malformed YAML: {short(problem)[1:-1]}") from None
    finally:
        loader.dispose()


__all__ = ["InputError", "read_file", "decode", "load_yaml", "short", "MAX_CONFIG_BYTES", "MAX_TABLE_BYTES"]
