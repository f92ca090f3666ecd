"""The workflows users run, above the physics modules: each takes objects (a `Case`, a
`PatchLayout`, weights, settings), returns a frozen result with `to_dict()`, prints nothing
and writes files only where a checkpoint path is given.

- `flutter_study`: both linear flutter boundaries and the in-vacuo frequencies of a case;
  `convergence_study` the same on a sequence of meshes with Richardson estimates;
  `directional_convergence` a boundary's mesh error split into its x and y parts, and the
  graded mesh of fewest nodes for an accuracy.
- `lco_study`: one limit-cycle run of a case's reduced model.
- `placement_study`: NFCG/NKFEG maps and the layout they select.
- `patched_reduced_model`: a case with a layout on — FE model and reduced model;
  `patch_effect_study` splits the patches' effect on λ_cr into their mass and stiffness.
- `control_study`: one LQR + EKF suppression run at one λ.
- `lambda_max_study`: the maximum flutter-free dynamic pressure with control;
  `robust_lambda_max_study` judges it at K switch-on states per λ on sweeps;
  `spillover_study` linearises the loop about rest on truth plants (spillover).
- `compare_layouts`: gradient-designed actuator layouts against the gain-norm layout;
  `objective_correlation` how well a candidate design objective ranks layouts by λ_max,
  `layout_correlation_study` that for a case over random and perturbed layouts
  (`correlation_layouts`) with the truth-plant candidates (`candidate_objectives`);
  `layout_design_space` the design space around a given layout.
- `rest_growth_design`: a layout refined by the truth loop's rest growth against the gain-norm
  layout, both judged by the robust λ_max on the truth plant; `rest_growth_gains` tunes the
  controller weights by the same measure, `pass_rate_gains` by the truth plant's soft pass rate
  of the λ_max test just past λ_max.
- `weights_study`: the robust λ_max on the truth plant over a grid of controller weights, with
  the peak voltage and control energy at λ_max.
"""

from ._compare import OBJECTIVES as OBJECTIVES
from ._compare import LayoutComparison as LayoutComparison
from ._compare import compare_layouts as compare_layouts
from ._compare import design_settings as design_settings
from ._compare import layout_design_space as layout_design_space
from ._compare import refine_start as refine_start
from ._control import ControlStudy as ControlStudy
from ._control import control_study as control_study
from ._flutter import ConvergenceStudy as ConvergenceStudy
from ._flutter import DirectionalConvergence as DirectionalConvergence
from ._flutter import FlutterStudy as FlutterStudy
from ._flutter import convergence_study as convergence_study
from ._flutter import directional_convergence as directional_convergence
from ._flutter import flutter_study as flutter_study
from ._flutter import richardson_estimate as richardson_estimate
from ._flutter import richardson_order as richardson_order
from ._lambda_max import BISECTION_RTOL as BISECTION_RTOL
from ._lambda_max import SPILLOVER_FRACTIONS as SPILLOVER_FRACTIONS
from ._lambda_max import SPILLOVER_PLANTS as SPILLOVER_PLANTS
from ._lambda_max import LambdaMaxStudy as LambdaMaxStudy
from ._lambda_max import RobustLambdaMaxStudy as RobustLambdaMaxStudy
from ._lambda_max import SpilloverStudy as SpilloverStudy
from ._lambda_max import lambda_max_study as lambda_max_study
from ._lambda_max import robust_lambda_max_study as robust_lambda_max_study
from ._lambda_max import spillover_study as spillover_study
from ._lco import LCOStudy as LCOStudy
from ._lco import lco_study as lco_study
from ._objectives import LayoutCorrelation as LayoutCorrelation
from ._objectives import ObjectiveCorrelation as ObjectiveCorrelation
from ._objectives import candidate_objectives as candidate_objectives
from ._objectives import correlation_layouts as correlation_layouts
from ._objectives import layout_correlation_study as layout_correlation_study
from ._objectives import objective_correlation as objective_correlation
from ._pass_rate import PASS_RATE_ABOVE as PASS_RATE_ABOVE
from ._pass_rate import PASS_RATE_PHASES as PASS_RATE_PHASES
from ._pass_rate import PassRateGains as PassRateGains
from ._pass_rate import PassRateStages as PassRateStages
from ._pass_rate import lambda_max_horizon as lambda_max_horizon
from ._pass_rate import pass_rate_design_space as pass_rate_design_space
from ._pass_rate import pass_rate_gains as pass_rate_gains
from ._patched import ACTUATORS as ACTUATORS
from ._patched import PatchedModel as PatchedModel
from ._patched import PatchEffect as PatchEffect
from ._patched import patch_effect_study as patch_effect_study
from ._patched import patched_reduced_model as patched_reduced_model
from ._placement import PlacementStudy as PlacementStudy
from ._placement import placement_study as placement_study
from ._rest_growth import GAIN_OBJECTIVES as GAIN_OBJECTIVES
from ._rest_growth import REST_SCAN as REST_SCAN
from ._rest_growth import RestGrowthDesign as RestGrowthDesign
from ._rest_growth import RestGrowthGains as RestGrowthGains
from ._rest_growth import rest_growth_design as rest_growth_design
from ._rest_growth import rest_growth_gains as rest_growth_gains
from ._weights import WEIGHT_GRID as WEIGHT_GRID
from ._weights import WeightsStudy as WeightsStudy
from ._weights import weights_study as weights_study
