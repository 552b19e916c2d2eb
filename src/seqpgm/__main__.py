"""``python -m seqpgm`` runs the command line."""

from seqpgm.cli import main

if __name__ == "__main__":
    main()
