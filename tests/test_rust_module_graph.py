"""The import graphs of the Rust crates' modules have no circle (issue 15).

One graph per crate: ilc-core (rust/src) and ilc-expr (rust/expr/src). Nodes: the
crate's top-level modules (``mod x;`` in its lib.rs) and, for ilc-expr, whose lib.rs
holds the expression plant itself, the root ``lib``. A file belongs to the node of its
path (rust/src/laws/p_type.rs to ``laws``). An edge a -> b is any reference in a's code
(comments and strings stripped, tests included) to ``crate::b...`` (also inside ``use
crate::{...}`` groups, and names re-exported at the crate root, resolved through lib.rs's
``pub use``; other root names of ilc-expr are ``lib``'s), to ``super::``/``self::``
paths that leave a's node, or to a's own child modules by their bare names
(``avx2::Shape`` in ilc-expr's lib.rs).

The graph must be acyclic once the edges of ``KNOWN`` are removed: those are the
circles not yet cut, each with the reason. An entry that no longer exists fails too, so
the list shrinks as circles are cut.
"""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
SRC = ROOT / "rust" / "src"
EXPR = ROOT / "rust" / "expr" / "src"
# Modules whose submodules are nodes of their own (none since expressions became a crate).
SPLIT: set = set()

# Edges that still close a circle, and why they are still there. Each must exist and
# close a circle (else the test says to remove it).
KNOWN = {
    # `Plant::builtin()` returns `Builtin`, an enum of references to the concrete
    # plants (the engine's and the batch's fast paths dispatch on it, the binding
    # matches on it), and `Plant::input_limits()` returns `plants::InputLimits`: the
    # trait's module names the plants that implement it. Cutting it means the
    # engine's fast paths behind a hook (as the batch's lane kernels are, through
    # `lane_group::LaneBatch`) and `InputLimits` beside the trait.
    ("plant", "plants"),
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


def root_names(src, modules):
    """Names re-exported at the crate root -> the module they come from."""
    names = {}
    lib = strip((src / "lib.rs").read_text())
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


def node_of(segments, modules, subs, names, root=None):
    """The graph node a path from the crate root names (None if none; `root` for the
    root's own items where the root is a node)."""
    if not segments:
        return root
    first = segments[0]
    if first not in modules:
        return names.get(first, root)
    if first in SPLIT and len(segments) > 1 and segments[1] in subs[first]:
        return f"{first}::{segments[1]}"
    return first


def file_module(src, path):
    """The module path of a file, as segments from the crate root."""
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts == ["lib"]:
        return []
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


def module_graph(src=SRC, root=None):
    """Nodes and edges of the crate at `src`; `root`: the node of lib.rs's own code
    (None where lib.rs only declares and re-exports)."""
    modules = set(declared_modules(src / "lib.rs"))
    subs = {m: set(declared_modules(src / m / "mod.rs")) for m in SPLIT if (src / m).is_dir()}
    names = root_names(src, modules)
    edges = {}
    for path in sorted(src.rglob("*.rs")):
        if path.parent == src and path.name == "lib.rs" and root is None:
            continue
        here = file_module(src, path)
        source = node_of(here, modules, subs, names, root)
        code = strip(path.read_text())
        depth_at = inline_depths(code)
        children = set(declared_modules(path))
        for m in re.finditer(r"(?<![:\w])([a-z_0-9]+)::", code):
            if m.group(1) in children and depth_at(m.start()) == 0:
                target = node_of(here + [m.group(1)], modules, subs, names, root)
                if target and target != source:
                    edges.setdefault((source, target), []).append(f"{path.relative_to(src)}:{code.count(chr(10), 0, m.start()) + 1}")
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
                target = node_of(base + segments, modules, subs, names, root)
                if target and target != source:
                    edges.setdefault((source, target), []).append(f"{path.relative_to(src)}:{code.count(chr(10), 0, m.start()) + 1}")
    return modules | {f"{m}::{s}" for m in subs for s in subs[m]} | ({root} if root else set()), edges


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
    assert {"batch", "engine", "plant", "lane_group"} <= nodes
    for edge in [("engine", "rollout"), ("batch", "laws"), ("lifted", "reachability"), ("batch", "lane_group")]:
        assert edge in edges, f"{edge} not found: the scanner misses references"
    nodes, edges = module_graph(EXPR, root="lib")
    assert {"lib", "program", "native", "avx2", "lane_batch"} <= nodes
    for edge in [("native", "graph"), ("lib", "avx2"), ("lane_batch", "lib"), ("lib", "program")]:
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


def test_expression_modules_import_each_other_in_no_circle():
    nodes, edges = module_graph(EXPR, root="lib")
    found = cycles(nodes, edges)
    detail = "\n".join(f"  {' -> '.join(comp)}: " + ", ".join(f"{a} -> {b} ({edges[(a, b)][0]})" for (a, b) in sorted(edges) if a in comp and b in comp) for comp in found)
    assert not found, f"import circles among ilc-expr's modules:\n{detail}"
