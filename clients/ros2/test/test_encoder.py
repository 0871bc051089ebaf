"""Unit tests of the camera encoder's preprocessing and model run (numpy and onnxruntime, no
ROS; run with the ROS 2 venv's python, which has both: daemon/tests/ros2.rs).

Environment: COVIS_ENC_MODEL, the tiny `enc` test model.
"""

import os
import sys
import unittest

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from covis_ros2.encoder import SIDE, Encoder, ImageError, image_to_input  # noqa: E402


def gradient(width, height, channels=3):
    """An image whose pixel (y, x) is (x % 256, y % 256, (x + y) % 256[, 255])."""
    y, x = np.mgrid[0:height, 0:width]
    planes = [x % 256, y % 256, (x + y) % 256, np.full_like(x, 255)][:channels]
    return np.stack(planes, axis=-1).astype(np.uint8)


class PreprocessTest(unittest.TestCase):
    def test_a_224_rgb_image_maps_one_to_one(self):
        img = gradient(SIDE, SIDE)
        x = image_to_input(img.tobytes(), SIDE, SIDE, "rgb8", SIDE * 3)
        self.assertEqual(x.shape, (1, 3, SIDE, SIDE))
        self.assertEqual(x.dtype, np.float32)
        np.testing.assert_allclose(x[0].transpose(1, 2, 0), img / 255.0, atol=1e-7)

    def test_bgr_and_padding_rows_and_centre_crop(self):
        w, h = 640, 480
        rgb = gradient(w, h)
        step = w * 3 + 8  # padded rows
        buf = np.zeros((h, step), dtype=np.uint8)
        buf[:, :w * 3] = rgb[:, :, ::-1].reshape(h, w * 3)
        x = image_to_input(buf.tobytes(), w, h, "bgr8", step)
        # The centre square starts at column 80; output pixel (0, 0) is input (0, 80).
        np.testing.assert_allclose(x[0, :, 0, 0], rgb[0, 80] / 255.0, atol=1e-7)
        last = (223 * 480) // 224
        np.testing.assert_allclose(x[0, :, 223, 223], rgb[last, 80 + last] / 255.0, atol=1e-7)

    def test_rgba_and_mono(self):
        rgba = gradient(SIDE, SIDE, 4)
        x = image_to_input(rgba.tobytes(), SIDE, SIDE, "rgba8", SIDE * 4)
        np.testing.assert_allclose(x[0, 2], rgba[:, :, 2] / 255.0, atol=1e-7)
        mono = gradient(SIDE, SIDE, 1)
        x = image_to_input(mono.tobytes(), SIDE, SIDE, "mono8", SIDE)
        np.testing.assert_allclose(x[0, 0], x[0, 2])

    def test_bad_images_are_refused(self):
        with self.assertRaises(ImageError):
            image_to_input(b"\0" * 12, 2, 2, "yuv422", 4)
        with self.assertRaises(ImageError):
            image_to_input(b"\0" * 11, 2, 2, "rgb8", 6)


class EncoderTest(unittest.TestCase):
    def test_the_tiny_model_gives_an_s_by_f_f16_embedding(self):
        enc = Encoder(os.environ["COVIS_ENC_MODEL"])
        self.assertEqual((enc.rows, enc.features), (128, 24))
        x = image_to_input(gradient(SIDE, SIDE).tobytes(), SIDE, SIDE, "rgb8", SIDE * 3)
        out = enc.encode(x)
        self.assertEqual(len(out), 128 * 24 * 2)
        values = np.frombuffer(out, dtype="<f2")
        self.assertTrue(np.isfinite(values).all())
        self.assertNotEqual(out, enc.encode(np.zeros_like(x)))  # it depends on the image


if __name__ == "__main__":
    unittest.main(verbosity=2)
