"""Read TensorBoard event files with TensorBoard's own loader; print one JSON line:
{"records": N, "scalars": [[step, tag, value], ...]} (used by tests/tensorboard.rs)."""
import glob
import json
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader  # noqa: E402


def main(d):
    records, scalars = 0, []
    for f in sorted(glob.glob(os.path.join(d, "events.out.tfevents.*"))):
        for e in EventFileLoader(f).Load():
            records += 1
            for v in e.summary.value:
                if v.HasField("simple_value"):
                    x = v.simple_value
                else:
                    x = list(v.tensor.float_val)[0]
                scalars.append([e.step, v.tag, x])
    print(json.dumps({"records": records, "scalars": scalars}))


if __name__ == "__main__":
    main(sys.argv[1])
