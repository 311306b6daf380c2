"""``python -m augment.cli``: the same as the ``ovaug`` command."""

from . import main

if __name__ == "__main__":
    main()
