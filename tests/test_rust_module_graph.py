"""The import graph of the Rust core's modules has no circle (issue 15).

Nodes: the crate's top-level modules (``mod x;`` in rust/src/lib.rs) and, because
expressions are to become a crate of their own, each submodule of ``expr`` (``mod y;``
in rust/src/expr/mod.rs). A file belongs to the node of its path (rust/src/laws/p_type.rs
to ``laws``, rust/src/expr/avx2.rs to ``expr::avx2``). An edge a -> b is any reference
in a's code (comments and strings stripped, tests included: they move with a crate too)
to ``crate::b...`` (also inside ``use crate::{...}`` groups, and names re-exported at the
crate root, resolved through lib.rs's ``pub use``), to ``super::``/``self::`` paths that
leave a's node, or to a's own child modules by their bare names (``avx2::Shape`` in
expr/mod.rs).

The graph must be acyclic once the edges of ``KNOWN`` are removed: those are the
circles not yet cut, each with the reason. An entry that no longer exists fails too, so
the list shrinks as circles are cut.
"""

import pathlib
import re

SRC = pathlib.Path(__file__).resolve().parent.parent / "rust" / "src"
# Modules whose submodules are nodes of their own.
SPLIT = {"expr"}

# Edges that still close a circle, and why they are still there. Each must exist and
# close a circle (else the test says to remove it).
KNOWN = {
    # `Plant::builtin()` returns `Builtin`, an enum of references to the concrete
    # plants (the engine's and the batch's fast paths dispatch on it, the binding
    # matches on it), and `Plant::input_limits()` returns `plants::InputLimits`: the
    # trait's module names the plants that implement it. Cutting these means a
    # downcast hook instead of the enum (a public API change) and `InputLimits` beside
    # the trait.
    ("plant", "plants"),
    ("plant", "expr"),
    # The engine runs the single link's fused law (3) (plants/single_link_fused.rs),
    # which takes and returns the engine's types (LearningSetup, RunOptions,
    # LearningResult, History): a fast-path hook on `Plant` instead needs those types
    # in a module below both.
    ("engine", "plants"),
    # The model-based laws linearise with lifted.rs's `Linearization`, which takes
    # `laws::LearningGain`: the gain type would have to move below both (lifted.rs is
    # being edited elsewhere).
    ("laws", "lifted"),
    # The constrained law reads the actuator bounds (`plants::InputLimits`), and its
    # tests run on `plants::LinearTimeVarying`.
    ("laws", "plants"),
    # Test-only: the constrained law's unit tests run it through `learn_general`, and
    # the fused single link's through `single_link_reference`, both crate-private
    # comparisons that cannot move to tests/.
    ("laws", "engine"),
    ("plants", "reference"),
}


def strip(text):
    """The code with comments, string and char literals blanked (newlines kept)."""
    pattern = re.compile(r'(//[^\n]*|/\*.*?\*/)|(r(#*)".*?"\3|"(?:\\.|[^"\\])*"|\'(?:\\.|[^\\\'])\')', re.S)
    return pattern.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)) if m.group(1) else '""', text)


def declared_modules(path):
    return re.findall(r"^\s*(?:pub(?:\([a-z]+\))?\s+)?mod\s+([a-z_0-9]+)\s*;", strip(path.read_text()), re.M)


def root_names(modules):
    """Names re-exported at the crate root -> the module they come from."""
    names = {}
    lib = strip((SRC / "lib.rs").read_text())
    for m in re.finditer(r"pub\s+use\s+([a-z_0-9]+)::(\{[^}]*\}|[A-Za-z_0-9]+)\s*;", lib):
        if m.group(1) in modules:
            for name in re.findall(r"[A-Za-z_0-9]+", m.group(2)):
                names[name] = m.group(1)
    return names


def split_group(body):
    """The top-level comma-separated items of a `{...}` group's inside."""
    items, depth, start = [], 0, 0
    for i, ch in enumerate(body):
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(body[start:i])
            start = i + 1
    items.append(body[start:])
    return [item.strip() for item in items if item.strip()]


def read_path(code, i):
    """The path starting at code[i] (after a `crate::`, `super::` or `self::`) as lists
    of segments: one per item of any `{...}` groups."""
    m = re.compile(r"\s*([A-Za-z_0-9]+)\s*(::)?").match(code, i)
    if code[i:].lstrip().startswith("{"):
        start = code.index("{", i)
        depth = 0
        for j in range(start, len(code)):
            depth += {"{": 1, "}": -1}.get(code[j], 0)
            if depth == 0:
                break
        paths = []
        for item in split_group(code[start + 1 : j]):
            paths.extend(read_path(item, 0))
        return paths
    if not m:
        return [[]]
    head = [m.group(1)]
    if m.group(2):
        return [head + rest for rest in read_path(code, m.end())]
    return [head]


def node_of(segments, modules, subs, names):
    """The graph node a path from the crate root names (None if none)."""
    if not segments:
        return None
    first = segments[0]
    if first not in modules:
        first = names.get(first)
        if first is None:
            return None
        return first
    if first in SPLIT and len(segments) > 1 and segments[1] in subs[first]:
        return f"{first}::{segments[1]}"
    return first


def file_module(path):
    """The module path of a file, as segments from the crate root."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "mod":
        parts.pop()
    return parts


def inline_depths(code):
    """For each offset of `code`, how many inline `mod x { ... }` enclose it, as a
    function of the offset."""
    opens = [m.end() - 1 for m in re.finditer(r"\bmod\s+[a-z_0-9]+\s*\{", code)]
    spans, stack, depth = [], [], 0
    opens_set = set(opens)
    for i, ch in enumerate(code):
        if ch == "{":
            depth += 1
            if i in opens_set:
                stack.append((i, depth))
        elif ch == "}":
            if stack and stack[-1][1] == depth:
                spans.append((stack.pop()[0], i))
            depth -= 1
    return lambda offset: sum(1 for a, b in spans if a < offset < b)


def module_graph():
    modules = set(declared_modules(SRC / "lib.rs"))
    subs = {m: set(declared_modules(SRC / m / "mod.rs")) for m in SPLIT}
    names = root_names(modules)
    edges = {}
    for path in sorted(SRC.rglob("*.rs")):
        if path.name == "lib.rs":
            continue
        here = file_module(path)
        source = node_of(here, modules, subs, names)
        code = strip(path.read_text())
        depth_at = inline_depths(code)
        children = set(declared_modules(path))
        for m in re.finditer(r"(?<![:\w])([a-z_0-9]+)::", code):
            if m.group(1) in children and depth_at(m.start()) == 0:
                target = node_of(here + [m.group(1)], modules, subs, names)
                if target and target != source:
                    edges.setdefault((source, target), []).append(f"{path.relative_to(SRC)}:{code.count(chr(10), 0, m.start()) + 1}")
        for m in re.finditer(r"\b(crate|(?:super::)*super|self)::", code):
            kind = m.group(1)
            inline = depth_at(m.start())
            if kind == "crate":
                base = []
            else:
                ups = kind.count("super")
                # Within the file's inline modules (`mod tests { use super::*; }`): the
                # file's own module.
                if ups <= inline and (ups or inline):
                    continue
                base = here[: len(here) - (ups - inline)]
            for segments in read_path(code, m.end()):
                target = node_of(base + segments, modules, subs, names)
                if target and target != source:
                    edges.setdefault((source, target), []).append(f"{path.relative_to(SRC)}:{code.count(chr(10), 0, m.start()) + 1}")
    return modules | {f"{m}::{s}" for m in SPLIT for s in subs[m]}, edges


def cycles(nodes, edges):
    """The strongly connected components of more than one node (Tarjan)."""
    graph = {n: sorted({b for (a, b) in edges if a == n}) for n in nodes}
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def test_the_scanner_sees_the_references_it_must():
    # A check of the checker: edges every version of the core has, of each kind of
    # reference (a plain path, a `use crate::{...}` group, `super::` from a submodule
    # file, a name re-exported at the root).
    nodes, edges = module_graph()
    assert {"batch", "engine", "plant", "expr", "expr::program", "expr::native"} <= nodes
    for edge in [("engine", "rollout"), ("batch", "laws"), ("expr::native", "expr::graph"), ("lifted", "reachability"), ("expr", "expr::avx2")]:
        assert edge in edges, f"{edge} not found: the scanner misses references"


def test_core_modules_import_each_other_in_no_circle_but_the_known_ones():
    nodes, edges = module_graph()
    stale = sorted(edge for edge in KNOWN if edge not in edges)
    assert not stale, f"known edges that no longer exist (remove them from KNOWN): {stale}"
    remaining = {edge: where for edge, where in edges.items() if edge not in KNOWN}
    idle = sorted(edge for edge in KNOWN if not cycles(nodes, {**remaining, edge: edges[edge]}))
    assert not idle, f"known edges that no longer close a circle (remove them from KNOWN): {idle}"
    found = cycles(nodes, remaining)
    detail = "\n".join(
        f"  {' -> '.join(comp)}:\n" + "\n".join(f"    {a} -> {b}: {remaining[(a, b)][0]}" for (a, b) in sorted(remaining) if a in comp and b in comp)
        for comp in found
    )
    assert not found, f"import circles among the core's modules:\n{detail}"
