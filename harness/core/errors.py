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


class MethodError(HarnessError):
    """A method (TSM variant, variant file, external renderer, plugin) failed on one scene: a
    reported failure of that record, not of the run (compare keeps every other record)."""

    def __init__(self, method: str, what: str, stderr_tail: str = ""):
        super().__init__(f"method {method}: {what}")
        self.method, self.what, self.stderr_tail = method, what, stderr_tail


def os_error_message(path, e: OSError) -> str:
    """`PATH: cannot write (REASON); FIX` for an OSError met while writing `path`."""
    import errno

    why = e.strerror or str(e)
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        fix = "free space on that disk or choose another output folder (nothing half-written was kept)"
    elif e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        fix = "choose a folder you can write to"
    else:
        fix = "choose another output path"
    return f"{path}: cannot write ({why}); {fix}"
