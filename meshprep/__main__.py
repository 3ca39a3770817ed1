from meshprep.cli import entry

entry()
