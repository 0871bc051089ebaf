"""Camera to embedding: sensor_msgs/Image pixels to the `enc` model's input, the model run, and
the embedding as covisd publishes it. Needs numpy and onnxruntime, no ROS (unit-tested in
test/test_encoder.py); the bridge feeds it (bridge.py, parameter `encoder.model`).

The `enc` contract (docs/models.md): `image` [B, 3, 224, 224] f32, RGB in [0, 1] (normalisation
is inside the model), to `embedding` [B, S, F]. An image of any size is centre-cropped to a
square (the model was trained on square crops) and resampled to 224 x 224 by nearest pixel
(what a 15 Hz loop on a robot CPU affords; an image pipeline that already delivers 224 x 224
skips both). Encodings: rgb8, bgr8, rgba8, bgra8, mono8.
"""

import numpy as np

SIDE = 224

#: Channel order of each supported encoding, as indices into the pixel: (R, G, B).
CHANNELS = {"rgb8": (0, 1, 2), "bgr8": (2, 1, 0), "rgba8": (0, 1, 2), "bgra8": (2, 1, 0),
            "mono8": (0, 0, 0)}
PIXEL_BYTES = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


class ImageError(ValueError):
    """An image the encoder cannot take (its encoding, or a buffer that does not fit)."""


def image_to_input(data, width, height, encoding, step):
    """The `enc` input [1, 3, 224, 224] f32 for one image's raw buffer (sensor_msgs/Image)."""
    if encoding not in CHANNELS:
        raise ImageError(f"encoding {encoding!r}: expected one of {', '.join(CHANNELS)}")
    pixel = PIXEL_BYTES[encoding]
    if width < 1 or height < 1 or step < width * pixel or len(data) < step * height:
        raise ImageError(f"{width} x {height} {encoding} with step {step} does not fit "
                         f"{len(data)} bytes")
    rows = np.frombuffer(data, dtype=np.uint8, count=step * height).reshape(height, step)
    img = rows[:, :width * pixel].reshape(height, width, pixel)
    side = min(width, height)
    top, left = (height - side) // 2, (width - side) // 2
    index = (np.arange(SIDE) * side) // SIDE
    square = img[top + index][:, left + index]  # [224, 224, pixel]
    rgb = square[:, :, list(CHANNELS[encoding])]
    return (rgb.transpose(2, 0, 1)[None].astype(np.float32) / 255.0).copy()


class Encoder:
    """One `enc` model in ONNX Runtime (providers as onnxruntime names them, CPU last)."""

    def __init__(self, model_path, providers=("CPUExecutionProvider",)):
        import onnxruntime  # only where the encoder is used

        self.session = onnxruntime.InferenceSession(model_path, providers=list(providers))
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if [i.name for i in inputs] != ["image"] or list(inputs[0].shape[1:]) != [3, SIDE, SIDE]:
            raise ImageError(f"{model_path}: not an enc model (inputs "
                             f"{[(i.name, i.shape) for i in inputs]}; docs/models.md)")
        self.output = next((o.name for o in outputs if o.name == "embedding"), None)
        if self.output is None:
            raise ImageError(f"{model_path}: no output `embedding`")
        shape = outputs[0].shape
        self.rows, self.features = int(shape[1]), int(shape[2])

    def encode(self, image_input):
        """The embedding [S, F] as f16 little-endian bytes, covisd's wire format."""
        out = self.session.run([self.output], {"image": image_input})[0]
        return out[0].astype("<f2").tobytes()
