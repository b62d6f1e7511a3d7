import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def run_cli(capsys):
    """The project's command line as a user runs it: ``run_cli(argv) -> (exit status, stdout, stderr lines)``.

    argparse's own refusals (``SystemExit``) give their exit status, as a shell sees it.
    """
    from training import cli

    def run(argv: list[str]) -> tuple[int, str, list[str]]:
        try:
            status = cli.main(argv)
        except SystemExit as exc:
            status = exc.code
        captured = capsys.readouterr()
        return status, captured.out, captured.err.strip().splitlines()

    return run
