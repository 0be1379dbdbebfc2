"""Hermans et al., "Learning Contact Locations for Pushing and Orienting Unknown Objects", as a baseline.

The robot explores fixed-length pushes at many contacts of several objects with two feedback
controllers, scores each trial, and learns to predict the scores from the object's 2-D shape at
the contact; on a new object it picks the contact with the best predicted score.

Frames and units: meters, radians, seconds; object poses (x, y, theta) of the footprint's
geometric centre in the world (table) frame; contacts by their contour parameter ``s`` in
[0, 1) (arc length, counter-clockwise, :mod:`pokeplan.objects`); features in the *contact frame*
(origin at the contact, x towards the centroid); velocities in m/s in the world frame.

Modules, in the order data flows:

* :mod:`~pokeplan.hermans.features` - the 96-dim feature at a contact: a 6 x 6 local boundary
  histogram (band +-0.05 m) and a 12 x 5 log-polar shape context, binarised, each summing to 1;
* :mod:`~pokeplan.hermans.kernels` - exponential chi-squared kernels, weighted 0.3 local + 0.7 global;
* :mod:`~pokeplan.hermans.controllers` - the centroid-alignment (eq. 6-8) and rotate (eq. 9-10)
  controllers, the scores s_s (eq. 1) and s_r, and the 5 s trials on a world with
  ``push_controlled`` (:class:`pokeplan.worlds.base.ControlledPushing`, the PyBullet world);
* :mod:`~pokeplan.hermans.learner` - :class:`HermansModel`: two epsilon-SVRs on precomputed
  kernels (scikit-learn to fit, NumPy to predict) and its safetensors file;
* :mod:`~pokeplan.hermans.policy` - :class:`HermansPolicy` (``name = "hermans"``, for
  :func:`pokeplan.policies.run_policy` on any world) and the planner's contact prior
  (:func:`contact_weights`, :class:`StabilityPrior`, :func:`search_prior`).

Taken from the paper: the features (III-B; binarised and normalised, IV-C), the kernel (eq. 5)
and its weights, the SVR settings (straight: epsilon 0.3, C 2, gamma 2.5 local / 2.0 global;
rotate: epsilon 0.2, C 1, gamma 0.05 / 2.5), log targets, the controllers and gains
(sigma_gc 0.1, sigma_c 0.2, sigma_g 0.1, sigma_s 0.9), the trials (straight: goal 30 cm past the
centre along the contact-to-centre direction; rotate: start perpendicular to the nearest side of
the principal-axis bounding box, goal 180 degrees away; 5 s each), the evaluation (leave one
object out; the best predicted contact against random ones).

Chosen where the paper is silent (each module says more): the boundary is the convex contour
sampled every 1 mm (the paper: a point cloud's boundary); the shape context's radii are divided
by their mean and binned between 1/8 and 2 of it, clipped into the end bins; the first angle bin
is centred on the centroid direction and the local histogram is shifted half a bin along +x, so
a flat edge through the contact does not fall on bin edges; the pusher's speed is capped at
5 cm/s (the world's quasi-static speed); control runs at 30 Hz; eq. 10's sign is read in the
gripper's downward-pointing frame (the pusher turns *with* the object); scores are floored at
0.1 mm and 1 mrad before the logarithm; the policy discretises the controllers into 1-3 cm
pushes re-decided at every observation, so it runs on any world.
"""

from .controllers import (CentroidAlignmentController, RotatePushController, TrialResult, centroid_alignment_velocity,
                          push_stability_score, rotate_push_score, rotate_push_velocity, rotate_trial,
                          straight_trial)
from .features import FEATURE_DIM, local_histograms, shape_contexts, shape_features
from .kernels import chi2_distance, exp_chi2_kernel, hermans_kernel
from .learner import ROTATE, STRAIGHT, HermansModel, SVRParams, default_model_path, load_hermans_model
from .policy import HermansPolicy, StabilityPrior, contact_weights, search_prior

__all__ = ["shape_features", "local_histograms", "shape_contexts", "FEATURE_DIM", "chi2_distance", "exp_chi2_kernel",
           "hermans_kernel", "centroid_alignment_velocity", "rotate_push_velocity", "CentroidAlignmentController",
           "RotatePushController", "push_stability_score", "rotate_push_score", "straight_trial", "rotate_trial",
           "TrialResult", "HermansModel", "SVRParams", "STRAIGHT", "ROTATE", "default_model_path",
           "load_hermans_model", "HermansPolicy", "StabilityPrior", "contact_weights", "search_prior"]
