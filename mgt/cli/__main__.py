"""``python -m mgt.cli ...`` (used by ``torchrun``)."""

from mgt.cli.main import main

if __name__ == "__main__":
    raise SystemExit(main())
