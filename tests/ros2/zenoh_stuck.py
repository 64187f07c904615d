#!/usr/bin/env python3
"""A Zenoh subscriber that stops reading: it subscribes to everything camd publishes, takes
the first sample, then blocks in its callback until stdin closes — so Zenoh's receive path in
this process stalls and the TCP connection to camd backs up.

  zenoh_stuck.py --peer ENDPOINT

Prints "stuck" once it has blocked.
"""

import argparse
import sys
import threading

from zenoh_session import open_session


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--peer", required=True)
    args = ap.parse_args()
    session = open_session("peer", args.peer)
    released = threading.Event()

    def on_sample(_sample):
        if not released.is_set():
            print("stuck", flush=True)
            released.wait()

    sub = session.declare_subscriber("0/camd/**", on_sample)
    sys.stdin.read()
    released.set()
    sub.undeclare()
    session.close()


if __name__ == "__main__":
    main()
