"""The network-namespace hosts the multi-host flights run on (tests/support/netns.py) are made and
removed."""

from __future__ import annotations

import os

import pytest

from tests.support.netns import Hosts, available


def test_netns_hosts_are_made_and_removed():
    reason = available()
    if reason is not None:
        pytest.skip(reason)
    with Hosts(["a", "b"], subnet=78) as hosts:
        names = set(os.popen("ip netns list").read().split())
        assert {hosts.namespaces["a"], hosts.namespaces["b"]} <= names
        assert hosts.addresses == {"a": "10.78.0.1", "b": "10.78.0.2"}
    names = set(os.popen("ip netns list").read().split())
    assert not ({hosts.tag + "-a", hosts.tag + "-b"} & names)
