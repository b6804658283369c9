"""Regenerates the pickle fixtures of tests/pickle_fixtures.rs (run on request only).

    cd crates/dhm-data/tests/data && python3 make_fixtures.py

Every array is a[r][c] = 10 r + c + 0.25, shape (2, 3) (exact in float32).
"""
import pickle
import struct

import numpy as np

base = np.array([[10 * r + c + 0.25 for c in range(3)] for r in range(2)])

for proto in (2, 4, 5):
    for dtype in ("f4", "f8"):
        for order in ("C", "F"):
            a = np.array(base, dtype=dtype, order=order)
            assert a.flags.f_contiguous == (order == "F")
            with open(f"p{proto}_{dtype}_{order.lower()}.pkl", "wb") as f:
                pickle.dump(a, f, protocol=proto)

with open("p4_be_f4_c.pkl", "wb") as f:
    pickle.dump(base.astype(">f4"), f, protocol=4)
with open("p5_be_f8_f.pkl", "wb") as f:
    pickle.dump(np.asfortranarray(base.astype(">f8")), f, protocol=5)

# What Python 2 + numpy 1.x wrote for protocol 2: GLOBAL numpy.core.multiarray,
# Python 2 str (SHORT_BINSTRING / BINSTRING) for the typecode, dtype name and raw data.
raw = base.astype("<f4").tobytes()
py2 = (
    b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nq\x01cnumpy\nndarray\nq\x02K\x00\x85U\x01b\x87Rq\x03"
    b"(K\x01K\x02K\x03\x86cnumpy\ndtype\nq\x04U\x02f4K\x00K\x01\x87Rq\x05"
    b"(K\x03U\x01<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb\x89T" + struct.pack("<i", len(raw)) + raw
    + b"tb."
)
assert np.array_equal(pickle.loads(py2, encoding="latin1"), base.astype("f4"))
with open("py2_f4_c.pkl", "wb") as f:
    f.write(py2)
