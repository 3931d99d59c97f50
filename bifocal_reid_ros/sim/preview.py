"""One rendered frame as a picture: both views side by side with the true boxes."""
import cv2
import numpy as np

from bifocal_reid_ros.rig.rig import CAMERAS


def _colour(label: int) -> tuple:
    hue = (label * 47) % 180  # distinct neighbouring labels
    return tuple(int(c) for c in cv2.cvtColor(np.uint8([[[hue, 255, 255]]]), cv2.COLOR_HSV2RGB)[0, 0])


def preview_image(frame) -> np.ndarray:
    """Return both views of ``frame`` side by side (RGB), each true box drawn with its person id and label."""
    views = []
    for cam in CAMERAS:
        image = np.ascontiguousarray(getattr(frame, cam))
        thickness = max(1, round(image.shape[0] / 400))
        font = image.shape[0] / 1200
        for p in frame.people[cam]:
            x, y, w, h = (int(v) for v in p.box)
            colour = _colour(p.label)
            cv2.rectangle(image, (x, y), (x + w - 1, y + h - 1), colour, thickness)
            cv2.putText(image, f"{p.id} #{p.label}", (x, max(y - 4 * thickness, 12)),
                        cv2.FONT_HERSHEY_SIMPLEX, font, colour, thickness, cv2.LINE_AA)
        cv2.putText(image, cam, (8, round(40 * font) + 8), cv2.FONT_HERSHEY_SIMPLEX, font, (255, 255, 255),
                    thickness, cv2.LINE_AA)
        views.append(image)
    height = max(v.shape[0] for v in views)
    return np.hstack([np.pad(v, ((0, height - v.shape[0]), (0, 0), (0, 0))) for v in views])
