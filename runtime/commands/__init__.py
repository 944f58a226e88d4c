"""One module per top-level ``vtgrasp`` subcommand. Each defines ``register(subparsers)`` and is discovered by
:mod:`runtime.cli`, so a new command is a new file here and nothing else. Command modules import their heavy
dependencies inside their handlers, so ``vtgrasp --help`` stays fast and works on a robot-side install."""
