"""The handshake's proofs keep their bytes now that the transcript is packed
through `packing` (the network layer's one msgpack module): a node of an
earlier release, which packed it with msgpack directly, still accepts ours."""

import hashlib
import hmac

import msgpack

from rafting.net.handshake import Hello, mac


def test_the_mac_transcript_is_the_msgpack_list_earlier_releases_hashed():
    hello = Hello("cluster-a", "peer", 3, b"\x01" * 16)
    transcript = msgpack.packb([b"rafting-net-handshake", b"server", 1, "cluster-a", "peer", 3, 7,
                                b"\x01" * 16, b"\x02" * 16], use_bin_type=True)
    expected = hmac.new(b"token", transcript, hashlib.sha256).digest()
    assert mac("token", b"server", hello, 7, b"\x02" * 16) == expected


def test_an_admin_hello_without_a_node_id_packs_nil():
    hello = Hello("c", "admin", None, b"\x00" * 16)
    transcript = msgpack.packb([b"rafting-net-handshake", b"client", 1, "c", "admin", None, 0,
                                b"\x00" * 16, b"\x03" * 16], use_bin_type=True)
    assert mac(b"k", b"client", hello, 0, b"\x03" * 16) == hmac.new(b"k", transcript, hashlib.sha256).digest()
