"""One module per `shiner-uav` command: register(subparsers) and run(args) -> exit status."""
