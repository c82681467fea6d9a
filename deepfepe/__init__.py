"""deepfepe: the DeepFEPE ablation pipeline."""


def package_version() -> str:
    """The installed deepfepe version ('unknown (not installed)' for a source tree never installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("deepfepe")
    except PackageNotFoundError:
        return "unknown (not installed)"
