"""Train MELTS and its baselines: ``python train.py --help`` (the CLI lives in :mod:`sb3_melts.train`)."""

from sb3_melts.train import main

if __name__ == "__main__":
    main()
