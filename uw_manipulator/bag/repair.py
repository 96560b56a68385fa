"""Completing a bag whose recorder died (no rclpy)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from uw_manipulator.bag.reader import bag_file, channel_info, iter_messages
from uw_manipulator.bag.writer import BagWriter, write_metadata


def repair(path) -> dict:
    """Rewrite a bag whose recorder died: a complete MCAP (summary, index) and metadata.yaml.

    Every message that reached the disk is kept.  Returns the per-topic message counts.
    """
    path = Path(path)
    src = bag_file(path)
    chans = {t: (ty, q) for t, ty, q in channel_info(src)}
    tmp_dir = path.parent / f".{path.name}.repair"
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    w = BagWriter(tmp_dir, compression="zstd", min_free_bytes=0)
    for topic, (ty, q) in chans.items():
        w.add_topic(topic, ty, q)
    for topic, ty, t, data in iter_messages(src):
        w.write(topic, data, t)
    w.close()
    counts = {t.name: t.count for t in w.topics.values()}
    os.replace(w.file, src)
    files = [src.name]
    write_metadata(path, files, [(t.name, t.msgtype, t.qos, t.count) for t in w.topics.values()],
                   w.t_first or 0, w.t_last - (w.t_first or 0), "zstd")
    shutil.rmtree(tmp_dir)
    return counts
