#!/usr/bin/env python3
"""The crate's module dependency graph, and a check that it has the intended shape.

Reads every file under src/, finds the paths it names (`crate::...`,
`super::...`, `self::...`, in `use` items and inline), and resolves each to the
file of the longest module prefix that exists. A `mod x;` declaration is
containment, not a dependency; `#[cfg(test)]` modules are left out (a test may
reach anywhere). Prints the graph of top-level modules, then fails (exit 1) on:

- a cycle between files;
- a cycle between top-level modules;
- an edge that the layering below does not allow.

Usage: scripts/deps.py [--files]   (--files also prints the file-level edges)
"""
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

# The architecture: what each top-level module may use. Leaves first.
ALLOWED = {
    "units": set(),
    "xcp": set(),
    "dashboard": {"units"},
    "timing": set(),
    "cli": set(),
    "dbc": set(),
    "e2e": set(),
    "bus": {"dbc"},
    "model": {"units"},
    "solver": {"model", "units"},
    "tcu": {"model", "solver", "units"},
    "diag": {"units"},
    "can": {"diag", "tcu", "solver", "model", "dbc", "e2e", "bus", "units", "timing", "xcp", "dashboard"},
    "peers": {"can", "tcu", "dbc", "e2e", "bus", "units"},
    "sim": {"peers", "tcu", "model", "solver", "units"},
    "tools": {"dbc", "can"},
    "skin": {"can", "dbc", "e2e"},
    "config": {"diag", "can", "peers", "sim", "tcu", "model", "solver", "dbc", "e2e", "bus", "skin", "units"},
    "daemon": {"config", "diag", "can", "peers", "sim", "tcu", "solver", "dbc", "bus", "units", "timing", "dashboard"},
}


def module_of(path):
    """`src/a/b.rs` -> ("a", "b"); `src/a/mod.rs` -> ("a",); lib.rs -> ()."""
    rel = path.relative_to(SRC).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "mod" or (len(parts) == 1 and parts[0] in ("lib", "main")):
        parts = parts[:-1]
    return tuple(parts)


def strip(text):
    """Source without comments, string contents and #[cfg(test)] modules."""
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    text = re.sub(r'"(\\.|[^"\\])*"', '""', text)
    out, i = [], 0
    for m in re.finditer(r"#\[cfg\(test\)\]\s*(pub(\([^)]*\))?\s+)?mod\s+\w+\s*\{", text):
        if m.start() < i:
            continue
        out.append(text[i:m.start()])
        depth, j = 1, m.end()
        while j < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            j += 1
        i = j
    out.append(text[i:])
    return "".join(out)


def expand(tree):
    """`a::{b, c::{d, e}}` -> [a::b, a::c::d, a::c::e]."""
    tree = tree.replace(" ", "").replace("\n", "")
    depth, split = 0, None
    for k, ch in enumerate(tree):
        if ch == "{":
            if depth == 0 and split is None:
                split = k
            depth += 1
        elif ch == "}":
            depth -= 1
    if split is None:
        return [tree]
    prefix, body = tree[:split], tree[split + 1:-1]
    items, depth, start = [], 0, 0
    for k, ch in enumerate(body):
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(body[start:k])
            start = k + 1
    items.append(body[start:])
    return [p for it in items if it for p in expand(prefix + it)]


def paths_in(text):
    found = []
    for m in re.finditer(r"\buse\s+([^;]+);", text):
        found += expand(m.group(1))
    found += re.findall(r"\b(?:crate|super|self)(?:::\w+)+", text)
    # Paths that start at a child module (`quiet::Quiet`, `driveline::X`).
    found += re.findall(r"(?<![:\w])\w+(?:::\w+)+", text)
    return found


def resolve(path, here, modules):
    segs = [s for s in re.split(r"::", path.split(" as ")[0]) if s]
    if not segs:
        return None
    base = list(here)
    if segs[0] == "crate":
        base, segs = [], segs[1:]
    elif segs[0] in ("super", "self"):
        while segs and segs[0] in ("super", "self"):
            if segs[0] == "super":
                base = base[:-1]
            segs = segs[1:]
    elif tuple(base + [segs[0]]) not in modules:
        return None  # another crate, or an item of this module
    target = tuple(base)
    for s in segs:
        if tuple(list(target) + [s]) in modules:
            target = tuple(list(target) + [s])
        else:
            break
    return target


def cycles(graph):
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def main():
    files = sorted(SRC.rglob("*.rs"))
    modules = {module_of(f): f for f in files}
    file_edges, top_edges = {}, {}
    for f in files:
        here = module_of(f)
        text = strip(f.read_text())
        for p in paths_in(text):
            t = resolve(p, here, modules)
            if t is None or t == here or t not in modules:
                continue
            file_edges.setdefault(here, set()).add(t)
            if here and t and here[0] != t[0]:
                top_edges.setdefault(here[0], set()).add(t[0])
    fmt = lambda m: "::".join(m) or "crate"
    if "--files" in sys.argv:
        for a in sorted(file_edges):
            print(f"{fmt(a)} -> {', '.join(fmt(b) for b in sorted(file_edges[a]))}")
        print()
    print("module dependency graph (top-level modules):")
    for a in sorted(set(m[0] for m in modules if m)):
        print(f"  {a:8} -> {', '.join(sorted(top_edges.get(a, ()))) or '(leaf)'}")
    bad = []
    for comp in cycles({fmt(a): {fmt(b) for b in bs} for a, bs in file_edges.items()}):
        bad.append("file cycle: " + " <-> ".join(comp))
    for comp in cycles(top_edges):
        bad.append("module cycle: " + " <-> ".join(comp))
    for a, bs in sorted(top_edges.items()):
        if a not in ALLOWED:
            bad.append(f"module {a} is not in the layering of scripts/deps.py")
            continue
        for b in sorted(bs - ALLOWED[a]):
            bad.append(f"layering: {a} -> {b} is not allowed")
    for b in bad:
        print("error: " + b)
    if bad:
        return 1
    print("no cycles; every edge follows the layering")
    return 0


if __name__ == "__main__":
    sys.exit(main())
