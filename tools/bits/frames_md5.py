"""md5 of every message of a recording except the header and the thermo samples, in log order
(the header's own fields may change between versions, and a thermo sample carries the wall-clock
speed; the frames, contact records and scenes must not change)."""
import hashlib
import sys

from mcap.reader import make_reader

with open(sys.argv[1], "rb") as f:
    h = hashlib.md5()
    n = 0
    for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
        if channel.topic in ("/granflow/header", "/granflow/thermo"):
            continue
        h.update(channel.topic.encode())
        h.update(message.log_time.to_bytes(8, "little"))
        h.update(message.data)
        n += 1
    print(f"{h.hexdigest()}  {n} messages")
