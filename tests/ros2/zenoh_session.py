"""The Zenoh sessions the test scripts open: a peer of camd, or the router camd is a client of
(what rmw_zenohd would be). Multicast scouting off, as on the camera: endpoints are given."""

import json

import zenoh


def open_session(mode, endpoint):
    """`mode` "peer": connects to camd's `endpoint`; "router": listens on it."""
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("mode", json.dumps(mode))
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    conf.insert_json5(key, json.dumps([endpoint]))
    return zenoh.open(conf)
