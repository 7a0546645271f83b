"""The private-access rule of ``test_structure.py``: what a directory's modules take from others.

A module that talks to the rest of the package through public names only reads no private
attribute (``_name``) that its own directory does not define, imports no private name from
outside it and sets no private attribute on objects it is given.
"""

import ast
from typing import Dict, List, Set


def _private(name: str) -> bool:
    return name.startswith('_') and not name.startswith('__')


def private_access(sources: Dict[str, str]) -> List[str]:
    """Return the private names ``sources`` (one directory's modules: name -> text) take from
    other modules: a private attribute read that no module of the directory defines (def,
    class, module-level name, or ``self._x = ...``), a private name imported from a module
    outside it, and a private attribute set on anything but ``self`` (patched onto an object).
    """
    trees = {name: ast.parse(text) for name, text in sources.items()}
    own: Set[str] = set()
    for tree in trees.values():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                own.add(node.id)
            elif (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store)
                  and isinstance(node.value, ast.Name) and node.value.id == 'self'):
                own.add(node.attr)
            elif isinstance(node, ast.ImportFrom) and node.level == 1 and node.module is None:
                own.update(alias.asname or alias.name for alias in node.names)
    found = []
    for name, tree in sorted(trees.items()):
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and not (node.level == 1 and node.module is None):
                found += [(name, node.lineno, f'imports {alias.name} from {node.module}')
                          for alias in node.names if _private(alias.name)]
            if not (isinstance(node, ast.Attribute) and _private(node.attr)):
                continue
            if isinstance(node.ctx, ast.Store):
                if not (isinstance(node.value, ast.Name) and node.value.id == 'self'):
                    found.append((name, node.lineno, f'sets {node.attr} on another object'))
            elif node.attr not in own:
                found.append((name, node.lineno, f'reads {node.attr}'))
    return [f'{name}:{line} {what}' for name, line, what in sorted(found)]
