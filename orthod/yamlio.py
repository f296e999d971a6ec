"""Reading YAML that someone else wrote: bounded, and strict about keys.

PyYAML's ``safe_load`` keeps the last of two equal keys silently, follows
any number of aliases (a "billion laughs" document of a few hundred kB
expands to gigabytes once validated or walked) and takes any size. Every
file and request body orthod reads goes through :func:`load_yaml` instead:

- a document is at most :data:`MAX_DOCUMENT_BYTES`;
- a mapping with two equal keys is an error naming both lines;
- at most :data:`MAX_ALIASES` aliases, and the document expanded (aliases
  followed) at most :data:`MAX_EXPANDED_NODES` nodes; recursive aliases
  are refused;
- nesting deeper than Python's recursion allows is an error, not a crash.

Errors are :class:`YamlRefused` (a ``yaml.YAMLError`` with ``problem`` and
``problem_mark``, 0-based line like PyYAML's).
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.constructor import ConstructorError

#: a campaign or bench file is a few kB; nothing meaningful comes near this
MAX_DOCUMENT_BYTES = 1024 * 1024
#: aliases (``*name``) in one document: shared settings use a handful
MAX_ALIASES = 64
#: nodes of the document with every alias expanded (a campaign has a few hundred)
MAX_EXPANDED_NODES = 100_000

_MERGE_TAG = "tag:yaml.org,2002:merge"


class YamlRefused(yaml.YAMLError):
    """A document refused for its size, its aliases or a duplicate key."""

    def __init__(self, problem: str, mark: yaml.Mark | None = None) -> None:
        super().__init__(problem)
        self.problem = problem
        self.problem_mark = mark

    def __str__(self) -> str:
        if self.problem_mark is not None:
            return f"line {self.problem_mark.line + 1}: {self.problem}"
        return self.problem


class StrictLoader(yaml.SafeLoader):
    """SafeLoader counting aliases and refusing duplicate mapping keys."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.aliases = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                # types-PyYAML leaves Parser.peek_event unannotated (it returns an Event)
                mark = self.peek_event().start_mark  # type: ignore[no-untyped-call]
                raise YamlRefused(f"more than {MAX_ALIASES} aliases in one document", mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    raise ConstructorError(
                        "while constructing a mapping",
                        node.start_mark,
                        "found an unhashable key",
                        key_node.start_mark,
                    ) from None
                if first is not None:
                    raise YamlRefused(
                        f"duplicate key {key!r} (first given on line {first})",
                        key_node.start_mark,
                    )
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def expanded_size(node: yaml.Node) -> int:
    """Nodes of the tree under ``node`` with aliases followed; refuses cycles."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(n: yaml.Node) -> int:
        key = id(n)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise YamlRefused("a recursive alias (a node that contains itself)", n.start_mark)
        active.add(key)
        total = 1
        if isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                total += size(k) + size(v)
        elif isinstance(n, yaml.SequenceNode):
            for item in n.value:
                total += size(item)
        active.discard(key)
        if total > MAX_EXPANDED_NODES:
            raise YamlRefused(
                f"the document expands to more than {MAX_EXPANDED_NODES} nodes "
                "(aliases multiply it)",
                n.start_mark,
            )
        sizes[key] = total
        return total

    return size(node)


def load_yaml(text: str | bytes) -> tuple[Any, yaml.Node | None]:
    """(data, root node or None for an empty document) of one YAML document, bounded.

    Raises :class:`YamlRefused` for the limits above and ``yaml.YAMLError``
    for bad syntax.
    """
    size = len(text.encode("utf-8")) if isinstance(text, str) else len(text)
    if size > MAX_DOCUMENT_BYTES:
        raise YamlRefused(
            f"document of {size} bytes is larger than the limit of {MAX_DOCUMENT_BYTES} bytes"
        )
    loader = StrictLoader(text if isinstance(text, str) else text.decode("utf-8"))
    try:
        node = loader.get_single_node()
        if node is None:
            return None, None
        expanded_size(node)
        return loader.construct_document(node), node
    except RecursionError:
        raise YamlRefused("the document nests too deeply") from None
    finally:
        loader.dispose()
