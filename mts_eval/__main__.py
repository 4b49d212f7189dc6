"""``python -m mts_eval``: the mts-eval command line."""

from mts_eval.cli import main

if __name__ == "__main__":
    main()
