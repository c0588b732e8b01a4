"""Unit checks of the PX4-parity pieces without a SITL process: STATUSTEXT chunks, PROTOCOL_VERSION,
the MAVLink FTP NAK, the parameter names, takeoff altitudes and auto-disarm on a Vehicle, tlog stamps."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from autopilot.statustext import CHUNK_CHARS, StatusTexts


def _reassemble(msgs: list[M.MAVLink_statustext_message]) -> str:
    return "".join(m.text for m in sorted(msgs, key=lambda m: m.chunk_seq))


def test_statustext_short_texts_are_one_message_with_id_0() -> None:
    st = StatusTexts()
    for text in ("Armed", "x" * CHUNK_CHARS):
        (m,) = st.messages(M.MAV_SEVERITY_INFO, text)
        assert (m.id, m.chunk_seq, m.text) == (0, 0, text)


def test_statustext_long_texts_are_chunks_with_one_id() -> None:
    st = StatusTexts()
    text = "param set rejected: FW_AIRSPD_TRIM: 1e+09 outside [14, 30] and more words to pass a hundred"
    msgs = st.messages(M.MAV_SEVERITY_WARNING, text)
    assert len(msgs) == 2 and {m.id for m in msgs} == {1} and [m.chunk_seq for m in msgs] == [0, 1]
    assert all(m.severity == M.MAV_SEVERITY_WARNING for m in msgs)
    assert _reassemble(msgs) == text
    # a multiple of 50: an empty last chunk carries the NUL that ends it; the next text has the next id
    msgs = st.messages(M.MAV_SEVERITY_INFO, "y" * 100)
    assert [m.chunk_seq for m in msgs] == [0, 1, 2] and msgs[2].text == "" and {m.id for m in msgs} == {2}
    # the wire form: MAVLink 2 frames decode to the same chunks (extension fields kept)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    for m in st.messages(M.MAV_SEVERITY_INFO, "z" * 120):
        back = mav.parse_char(m.pack(mav))
        assert (back.id, back.text) == (3, m.text)


def test_statustext_ids_wrap_and_skip_0() -> None:
    st = StatusTexts()
    st._last_id = 0xFFFF
    assert {m.id for m in st.messages(0, "w" * 60)} == {1}


def test_protocol_version_crc_extra_is_mavgens() -> None:
    """PROTOCOL_VERSION (gone from pymavlink's dialects) packed by hand: the CRC extra as mavgen computes it."""
    from pymavlink.generator.mavcrc import x25crc

    from autopilot.telemetry import PROTOCOL_VERSION_CRC_EXTRA, protocol_version

    crc = x25crc()
    crc.accumulate_str("PROTOCOL_VERSION ")
    for typ, name, n in (("uint16_t", "version", 0), ("uint16_t", "min_version", 0), ("uint16_t", "max_version", 0),
                         ("uint8_t", "spec_version_hash", 8), ("uint8_t", "library_version_hash", 8)):  # fmt: skip
        crc.accumulate_str(f"{typ} {name} ")
        if n:
            crc.accumulate([n])
    assert (crc.crc & 0xFF) ^ (crc.crc >> 8) == PROTOCOL_VERSION_CRC_EXTRA
    msg_id, _, payload = protocol_version(None)  # type: ignore[arg-type]
    assert msg_id == 300 and payload == bytes([200, 0, 100, 0, 200])  # MAVLink 2 cuts the zero hashes


def test_ftp_requests_get_one_clean_answer_each() -> None:
    """Each FTP request: seq + 1, the session and the request's opcode echoed; a NAK carries its error code."""
    from autopilot import ftp

    def req(opcode: int, seq: int = 41, session: int = 3, data: bytes = b"") -> bytes:
        return ftp.HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data

    cases = {ftp.OP_OPEN_FILE_RO: ftp.ERR_FILE_NOT_FOUND, ftp.OP_LIST_DIRECTORY: ftp.ERR_FILE_NOT_FOUND,
             ftp.OP_BURST_READ_FILE: ftp.ERR_INVALID_SESSION, ftp.OP_CREATE_FILE: ftp.ERR_FILE_PROTECTED,
             99: ftp.ERR_UNKNOWN_COMMAND}  # fmt: skip
    for opcode, err in cases.items():
        out = ftp.reply_payload(req(opcode, data=b"@PARAM/param.pck"))
        assert out is not None and len(out) == ftp.PAYLOAD_BYTES
        seq, session, op, size, req_op, *_ = ftp.HEADER.unpack_from(out)
        assert (seq, session, op, size, req_op, out[ftp.HEADER.size]) == (42, 3, ftp.OP_NAK, 1, opcode, err)
    ack = ftp.reply_payload(req(ftp.OP_TERMINATE_SESSION, seq=0xFFFF))
    assert ack is not None and ftp.HEADER.unpack_from(ack)[:5] == (0, 3, ftp.OP_ACK, 0, ftp.OP_TERMINATE_SESSION)
    assert ftp.reply_payload(b"\x01\x02") is None  # too short to be a request
    assert ftp.reply_payload(req(ftp.OP_NAK)) is None  # a reply is never answered


def test_ftp_server_answers_the_sender_only_for_component_1() -> None:
    from autopilot.ftp import HEADER, OP_OPEN_FILE_RO, FtpServer

    sent: list[M.MAVLink_file_transfer_protocol_message] = []
    payload = list((HEADER.pack(7, 0, OP_OPEN_FILE_RO, 0, 0, 0, 0, 0)).ljust(251, b"\0"))
    for target_component, answered in ((1, True), (0, True), (100, False)):
        msg = M.MAVLink_file_transfer_protocol_message(0, 1, target_component, payload)
        msg._header = M.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
        sent.clear()
        assert FtpServer().handle(msg, sent.append)
        assert bool(sent) == answered
        if answered:
            assert (sent[0].target_system, sent[0].target_component) == (255, 190)
    assert not FtpServer().handle(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), sent.append)
