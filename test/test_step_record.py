import math

import pytest

from dq_nmpc_ros.ros.step_record import FIELDS, FLAG_SAFE, StepRecord, decode, encode


def test_a_record_survives_encode_and_decode():
    record = StepRecord(12.5, 'trajectory', 12.46, 'mission', 'ok', 0.31, 0.52, FLAG_SAFE)
    data = encode(record)
    assert len(data) == len(FIELDS) and all(isinstance(v, float) for v in data)
    assert decode(data) == record
    idle = StepRecord(3.0, 'idle', math.nan, None, 'idle', 0.0, 0.1)
    back = decode(encode(idle))
    assert back.phase is None and back.reference_kind == 'idle' and math.isnan(
        back.reference_stamp_s)


@pytest.mark.parametrize('change, message', [
    (dict(reference_kind='window'), 'unknown reference kind'),
    (dict(status='fine'), 'unknown status'),
    (dict(phase='cruise'), 'unknown phase'),
])
def test_unknown_codes_are_refused(change, message):
    fields = dict(odom_stamp_s=1.0, reference_kind='hold', reference_stamp_s=0.5,
                  phase='hold', status='ok', solve_ms=0.2, latency_ms=0.3)
    fields.update(change)
    with pytest.raises(ValueError, match=message):
        encode(StepRecord(**fields))


def test_bad_data_is_refused_when_decoding():
    good = encode(StepRecord(1.0, 'hold', 0.5, 'hold', 'ok', 0.2, 0.3))
    with pytest.raises(ValueError, match='has 8 numbers'):
        decode(good[:-1])
    with pytest.raises(ValueError, match='bad status code'):
        decode(good[:4] + [99.0] + good[5:])
