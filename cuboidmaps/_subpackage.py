"""Guard for the top-level folders that are subpackages of cuboidmaps (see pyproject.toml)."""


def guard(module_name: str, folder: str) -> None:
    """Refuse to be imported under the folder's bare name (e.g. `import datasets` run from the
    repository root, where Python puts the current folder on sys.path): that name belongs to
    other packages on PyPI, and ours is `cuboidmaps.<folder>`."""
    if module_name != f"cuboidmaps.{folder}":
        raise ImportError(f"the repository folder {folder!r} is the package cuboidmaps.{folder}; "
                          f"import it as 'cuboidmaps.{folder}', not {module_name!r}")
