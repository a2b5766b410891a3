"""User-facing errors: the CLI prints them without a traceback and exits with their code."""


class HarnessError(Exception):
    """An error the user can fix; its message names the file, the field and the fix."""

    exit_code = 2


class SpecError(HarnessError):
    """A scene spec is invalid. `problems` is a list of (key_path, message)."""

    def __init__(self, path, problems):
        self.path = str(path)
        self.problems = list(problems)
        super().__init__("\n".join(f"{self.path}: {k}: {m}" for k, m in self.problems))


class MeshError(HarnessError):
    pass


class ImageError(HarnessError):
    pass
