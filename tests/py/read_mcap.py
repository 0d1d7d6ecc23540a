"""Reads an MCAP file with readers we did not write: the `mcap` package (PyPI) and Foxglove's
published protobuf schemas (`foxglove-schemas-protobuf`), not the schemas the file carries.

python read_mcap.py FILE TOPIC
Prints one JSON object: every channel (topic, schema name, schema and message encodings), the
message count per topic, and every message of TOPIC (a foxglove.SceneUpdate) decoded: its
log time and, per entity, its id, timestamp and sphere positions.
"""

import json
import sys
from collections import Counter

from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader


def main(path, topic):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = [
            {
                "topic": c.topic,
                "schema": summary.schemas[c.schema_id].name,
                "schema_encoding": summary.schemas[c.schema_id].encoding,
                "message_encoding": c.message_encoding,
            }
            for c in summary.channels.values()
        ]
        counts = Counter()
        scenes = []
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            if channel.topic != topic:
                continue
            update = SceneUpdate()
            update.ParseFromString(message.data)
            scenes.append(
                {
                    "log_time": message.log_time,
                    "entities": [
                        {
                            "id": e.id,
                            "frame_id": e.frame_id,
                            "t": e.timestamp.seconds + e.timestamp.nanos * 1e-9,
                            "spheres": [
                                [s.pose.position.x, s.pose.position.y, s.pose.position.z]
                                for s in e.spheres
                            ],
                        }
                        for e in update.entities
                    ],
                }
            )
    json.dump({"channels": channels, "counts": counts, "scenes": scenes}, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
