"""Camera frames in qnav's MCAP files are Foxglove images (foxglove.RawImage,
protobuf): the encoder and the vendored schema agree with foxglove-sdk, an
independent protobuf reader (google.protobuf, from the file's own schema)
decodes the frames, and qnav replay gets the exact pixels back."""
from __future__ import annotations

import warnings

from mcap.reader import make_reader

from services.tools.recorder import RAW_IMAGE, RAW_IMAGE_FDS, McapLog, raw_image, raw_image_data, read_samples
from tests.support.samples import cmd as _cmd
from tests.support.samples import frame as _frame


def _foxglove():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from foxglove import messages

    return messages


def test_the_encoder_and_the_schema_are_foxglove_sdks():
    m = _foxglove()
    for stamp, w, h in ((1.000000005, 4, 2), (1765000000.25, 320, 240), (0.0, 1, 1)):
        data = bytes(i % 251 for i in range(w * h))
        sec = int(stamp)
        ref = m.RawImage(timestamp=m.Timestamp(sec=sec, nsec=round((stamp - sec) * 1e9)), frame_id="camera",
                         width=w, height=h, encoding="mono8", step=w, data=data).encode()
        assert raw_image(stamp, w, h, data) == ref
        assert raw_image_data(ref) == data
    s = m.RawImage.get_schema()
    assert (s.name, s.encoding, s.data) == (RAW_IMAGE, "protobuf", RAW_IMAGE_FDS)


def test_frames_in_an_mcap_file_read_as_foxglove_images_and_replay_exactly(tmp_path):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    path = str(tmp_path / "f.mcap")
    log = McapLog(path)
    sent = []
    for i in range(3):
        k, px, hdr = _frame("r1", i, w=16, h=12)
        log.add(1_000_000_000 + i, k, px, hdr)
        sent.append((k, px, hdr))
        k2, p2, _ = _cmd("r1", i)
        log.add(1_000_000_000 + i, k2, p2, None)
        sent.append((k2, p2, None))
    log.add(2_000_000_000, "qnav/r1/base/frame", b"short", sent[0][2])  # pixels that do not fit the header: kept raw
    log.close()
    with open(path, "rb") as f:
        images = [(sch, ch, msg) for sch, ch, msg in make_reader(f).iter_messages() if ch.topic.endswith("#payload")]
    assert len(images) == 3
    sch = images[0][0]
    assert (sch.name, sch.encoding, images[0][1].message_encoding) == ("foxglove.RawImage", "protobuf", "protobuf")
    fds = descriptor_pb2.FileDescriptorSet.FromString(sch.data)  # the file's own schema, nothing of qnav's
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.RawImage"))
    for i, (_, _, msg) in enumerate(images):
        img = cls.FromString(msg.data)
        assert (img.width, img.height, img.encoding, img.step, img.frame_id) == (16, 12, "mono8", 16, "camera")
        assert img.data == sent[2 * i][1]
        assert abs(img.timestamp.seconds + img.timestamp.nanos / 1e9 - i * 0.1) < 1e-6
    got = [(k, p, a) for _, k, p, a in read_samples(path)]
    assert got[:6] == sent
    assert got[6] == ("qnav/r1/base/frame", b"short", sent[0][2])
