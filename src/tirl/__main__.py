"""`python -m tirl` runs the command-line tool, as `tirl` does."""

from tirl.cli import main

raise SystemExit(main())
