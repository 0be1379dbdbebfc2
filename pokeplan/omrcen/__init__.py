"""Omrčen et al., "Autonomous acquisition of pushing actions to support object grasping with a
humanoid robot" (Humanoids 2009), as a working baseline: one learned pushing rule for many shapes.

    from pokeplan.omrcen import load_training_set, fit, OmrcenPolicy, solve_inverse
    ts = load_training_set(["data/box_uniform.sqlite", "data/triangle.sqlite", ...])  # several objects
    net, record = fit(ts, seed=0)                      # 300-10-3 tansig, Levenberg-Marquardt
    net.save("omrcen.safetensors")
    policy = OmrcenPolicy("hexagon", "reposition", model=net)   # or model=None: models/omrcen.safetensors
    push, target = policy.next_push(pose, goal)        # the protocol of pokeplan.policies.run_policy

Units and frames: meters and radians. Object frame as everywhere in pokeplan (origin at the
footprint's area centroid). The *push frame* has its origin at the contact point and its u axis
along the push direction ``alpha_p + beta_p``, v to the left. The network's outputs are the
object's motion in the push frame; :meth:`OmrcenNetwork.motion` and :meth:`OmrcenNetwork.predict`
turn them into the object frame.

Taken from the paper: the binarised object image reduced to 20 x 15 pixels, rotated and
translated so that the push point and direction sit at one place of the retina (Fig. 5), pixel
values in [0, 1]; a two-layer network with 300 inputs, 10 tansig hidden units and 3 tansig
outputs (the object's velocity x, y and rotation, normalised to [-1, 1]), trained by
Levenberg-Marquardt; one network over several objects, including shapes never pushed; only
samples with significant motion; the Fig. 10 error (mean error of the predicted motion direction);
the inverse problem, equation 1 (weighted squared error between desired and predicted motion,
minimised over the point and angle of push by classical optimisation from several starts, only
the direction of motion counted); "pushing to a desired location" as a feedback loop of pushes.

Chosen where the paper is silent (each module says more):

* the image (:mod:`.retina`): drawn from the :class:`~pokeplan.objects.ObjectSpec` footprint
  polygon, not a camera: each pixel is the fraction of its area inside the footprint (3 x 3
  sub-samples per pixel with a one-sub-sample linear ramp across the contour, so the image moves
  continuously with the push); **1 cm per pixel** (a 20 x 15 cm view), the push direction along
  +column, the **contact point fixed at column 3.0, row 7.5** (continuous pixel coordinates from
  the left and top edges: 3 cm of view behind the contact, 17 cm ahead, 7.5 cm to each side);
  the centre of mass is invisible to the image, as it is to the paper's camera;
* the target (:mod:`.training`): PyBullet's pushes are quasi-static at a constant pusher speed,
  so the velocity stand-in is the displacement per meter of pusher travel, ``(R(-phi)(dx, dy),
  dgamma) / d_p`` (the mean velocity over the pusher's speed), scaled into [-1, 1] by the training
  set's largest component (one scale for both translation axes, one for rotation);
  "significant motion" is at least 2 mm;
* training (:mod:`.network`): Matlab ``trainlm``'s schedule and defaults (mu 1e-3, x10 / x0.1,
  6 validation failures, best validation epoch kept, constant pixels removed), a 15 % validation
  split per object, Nguyen-Widrow initial weights from a seed; inputs mapped to [-1, 1];
* the inverse problem (:mod:`.inverse`): the unknowns are the control's contour parameter and
  push angle, ``|beta| < beta_max`` (exploration's range), a 64 x 5 start grid, the best 4
  refined by L-BFGS-B with the contact kept on its edge; W = (1, 1, 0);
* the loop (:mod:`.policy`): a 5 cm push (shorter near the goal so that the predicted motion
  does not overshoot); the goal's orientation ignored for task "reposition" (the paper), and for
  "reorient" / "both" a pure turn asked of the same equation 1 (an extension).
"""

from .inverse import InverseSolution, motion_error, predicted_outputs, solve_inverse
from .network import HIDDEN, OUTPUTS, LMResult, OmrcenNetwork, train_lm
from .policy import TASKS, OmrcenPolicy, default_model_path, load_default_model
from .retina import RetinaConfig, as_image, retina_coordinates, retina_from_features, retina_images, retina_points
from .training import (MIN_TRANSLATION, TrainingSet, direction_errors, draw_per_object, fit, load_training_set,
                       normalise, output_scale, split_per_object, velocity_targets)

__all__ = [
    "RetinaConfig", "retina_images", "retina_from_features", "retina_coordinates", "retina_points", "as_image",
    "OmrcenNetwork", "LMResult", "train_lm", "HIDDEN", "OUTPUTS",
    "TrainingSet", "load_training_set", "velocity_targets", "output_scale", "normalise", "fit", "direction_errors",
    "split_per_object", "draw_per_object", "MIN_TRANSLATION",
    "InverseSolution", "solve_inverse", "motion_error", "predicted_outputs",
    "OmrcenPolicy", "default_model_path", "load_default_model", "TASKS",
]
