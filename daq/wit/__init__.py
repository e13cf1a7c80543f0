"""WIT protocol of the WT9011G4K: decoder, frame encoders, commands and unit scaling."""

from daq.wit.codec import (
    Decoded,
    Decoder,
    DecoderStats,
    Frames,
    RegisterReply,
    encode_packet61,
    encode_reply5f,
    encode_reply71,
    encode_standard,
    framing_of,
)

__all__ = [
    "Decoded",
    "Decoder",
    "DecoderStats",
    "Frames",
    "RegisterReply",
    "encode_packet61",
    "encode_reply5f",
    "encode_reply71",
    "encode_standard",
    "framing_of",
]
