"""The package's floors, read from the source by an AST scan (nothing is imported).

physics -> bank -> dive -> configs -> run -> trainers: a module imports only from its
own floor or the floors below it, the floors import one another without cycles, and
only run/ and trainers/ touch the filesystem."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "diverjax"
FLOORS = {"sharding": 0, "physics": 1, "bank": 2, "dive": 3, "configs": 4, "run": 5,
          "trainers": 6}
# calls and modules that reach the filesystem
FILE_CALLS = {"open", "dump", "savez", "savez_compressed", "save", "load", "loadtxt", "savefig",
              "makedirs", "mkdir", "listdir", "remove", "rmtree", "exists", "isdir", "isfile",
              "scandir", "unlink", "rmdir", "walk",
              "write_text", "read_text", "imwrite", "glob"}
FILE_MODULES = {"pathlib", "shutil", "glob", "tempfile", "orbax", "orbax.checkpoint",
                "pickle", "imageio"}


def _modules():
  for path in sorted(ROOT.rglob("*.py")):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    yield path, "diverjax" + "".join("." + p for p in parts)


def _floor(module: str):
  parts = module.split(".")
  if parts[0] != "diverjax" or len(parts) < 2:
    return None
  return FLOORS[parts[1]]


def _imports(tree: ast.AST, module: str):
  """Every diverjax module that the tree imports, at any depth (functions too)."""
  out = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      out |= {a.name for a in node.names}
    elif isinstance(node, ast.ImportFrom) and node.module:
      base = node.module
      if node.level:
        base = ".".join(module.split(".")[:-node.level] + [node.module])
      out.add(base)
      out |= {f"{base}.{a.name}" for a in node.names}
  return {m for m in out if m.startswith("diverjax.") and _resolves(m)}


def _resolves(module: str) -> bool:
  rel = pathlib.Path(*module.split(".")[1:])
  return (ROOT / rel).with_suffix(".py").exists() or (ROOT / rel / "__init__.py").exists()


GRAPH = {name: _imports(ast.parse(path.read_text()), name) for path, name in _modules()}
TREES = {name: ast.parse(path.read_text()) for path, name in _modules()}


def test_every_module_is_on_a_floor():
  assert len(GRAPH) > 20
  for name in GRAPH:
    if name != "diverjax":
      assert _floor(name) is not None, name


@pytest.mark.parametrize("name", sorted(n for n in GRAPH if n != "diverjax"))
def test_imports_go_down_only(name):
  mine = _floor(name)
  up = sorted(m for m in GRAPH[name] if (_floor(m) or 0) > mine)
  assert not up, f"{name} (floor {mine}) imports higher floors: {up}"


def test_no_import_cycles():
  state = {}

  def visit(n, stack):
    state[n] = 1
    for m in sorted(GRAPH.get(n, ())):
      if m not in GRAPH or m == n:
        continue
      assert state.get(m) != 1, "import cycle: " + " -> ".join(stack + [n, m])
      if m not in state:
        visit(m, stack + [n])
    state[n] = 2

  for n in sorted(GRAPH):
    if n not in state:
      visit(n, [])


def _file_access(tree: ast.AST):
  hits = []
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      hits += [a.name for a in node.names if a.name in FILE_MODULES]
    elif isinstance(node, ast.ImportFrom) and node.module in FILE_MODULES:
      hits.append(node.module)
    elif isinstance(node, ast.Call):
      f = node.func
      name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
      if name in FILE_CALLS:
        hits.append(f"{ast.unparse(f)}()")
  return hits


# The config's validation checks that the paths a config names exist before anything compiles.
ALLOWED = {"diverjax.configs.checks": {"os.path.isdir()", "os.path.isfile()"}}


@pytest.mark.parametrize("name", sorted(n for n in GRAPH
                                        if n.split(".")[1:2] and n.split(".")[1] in
                                        ("sharding", "physics", "bank", "dive", "configs")))
def test_only_run_and_trainers_touch_files(name):
  hits = [h for h in _file_access(TREES[name]) if h not in ALLOWED.get(name, ())]
  assert not hits, f"{name} touches the filesystem: {hits}"


def test_the_scan_sees_a_violation():
  """The checks above are live: a lower floor importing a higher one is caught."""
  tree = ast.parse("from diverjax.run import checkpoint\nimport shutil\nopen('x')\n")
  assert "diverjax.run.checkpoint" in _imports(tree, "diverjax.bank.x")
  assert _file_access(tree) == ["shutil", "open()"]
