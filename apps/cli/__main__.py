from apps.cli.main import entry

entry()
