"""The metrics logger: JSONL rows and TensorBoard events, and what a resume keeps of them."""

import json
import struct

from tensorboardX.proto import event_pb2

from mjx_toolgym.sac.logger import MetricsLogger


def _events(tb_dir):
    """Every event of every file under `tb_dir`, in file order (TFRecord framing)."""
    events = []
    for path in sorted(tb_dir.iterdir()):
        data = path.read_bytes()
        at = 0
        while at < len(data):
            (length,) = struct.unpack("<Q", data[at : at + 8])
            event = event_pb2.Event()
            event.ParseFromString(data[at + 12 : at + 12 + length])
            events.append(event)
            at += 12 + length + 4
    return events


def _log_epochs(logger, epochs, value):
    for epoch in epochs:
        logger.log(epoch, {"env_steps": 1600 * epoch, "return": value})


def test_resume_keeps_the_rows_and_events_up_to_the_checkpoint(tmp_path):
    logger = MetricsLogger(tmp_path, resume=False, start_epoch=0)
    _log_epochs(logger, [1, 2, 3, 4], -1.0)
    logger.close()
    # Resumed from the checkpoint of epoch 2: epochs 3 and 4 are logged again.
    logger = MetricsLogger(tmp_path, resume=True, start_epoch=2)
    _log_epochs(logger, [3, 4], -2.0)
    logger.close()
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [(row["epoch"], row["return"]) for row in rows] == [
        (1, -1.0),
        (2, -1.0),
        (3, -2.0),
        (4, -2.0),
    ]
    # TensorBoard is told to hide the first run's events after epoch 2's step (3200), and
    # nothing before it: the purge step is in the scalars' own units, env steps.
    events = _events(tmp_path / "tb")
    purges = [e.step for e in events if e.session_log.status == event_pb2.SessionLog.START]
    assert purges == [3201]
    shown = {}
    for event in events:
        if event.session_log.status == event_pb2.SessionLog.START:
            shown = {step: v for step, v in shown.items() if step < event.step}
        for value in event.summary.value:
            if value.tag == "return":
                shown[event.step] = value.simple_value
    assert shown == {1600: -1.0, 3200: -1.0, 4800: -2.0, 6400: -2.0}
