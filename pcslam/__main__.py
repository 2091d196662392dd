"""``python -m pcslam``: the ``pcslam`` command where its script is not on the path."""

from pcslam.cli import entry

# A worker process of the run imports this module again (as its parent's main): only the
# parent runs the command.
if __name__ == "__main__":
    entry()
