"""One module per `tirl` subcommand; each exposes `register(subparsers)`."""
