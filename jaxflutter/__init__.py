"""jaxflutter: differentiable nonlinear supersonic panel flutter and its active suppression.

Importing jaxflutter turns on JAX's float64 mode (`jax_enable_x64`): eigenproblems, Riccati
solves and limit-cycle integrations need it, and a silent float32 run would give wrong flutter
boundaries rather than an error.
"""

import importlib.metadata

import jax

jax.config.update("jax_enable_x64", True)

from .aerodynamics import (  # noqa: E402
    aerodynamic_damping as aerodynamic_damping,
    aerodynamic_influence as aerodynamic_influence,
    aerodynamic_stiffness as aerodynamic_stiffness,
    aeroelastic_stiffness as aeroelastic_stiffness,
)
from .assembly import (  # noqa: E402
    FEModel as FEModel,
    Panel as Panel,
    assemble as assemble,
    deflection_matrix as deflection_matrix,
)
from .control import (  # noqa: E402
    ClosedLoopNoise as ClosedLoopNoise,
    ClosedLoopResponse as ClosedLoopResponse,
    ControlWeights as ControlWeights,
    LambdaMax as LambdaMax,
    LambdaMaxCheck as LambdaMaxCheck,
    LambdaMaxNotFound as LambdaMaxNotFound,
    LambdaMaxRun as LambdaMaxRun,
    RobustLambdaMax as RobustLambdaMax,
    SweepPoint as SweepPoint,
    SuppressionMargin as SuppressionMargin,
    SuppressionSweep as SuppressionSweep,
    TRUTH_PLANT_WEIGHTS as TRUTH_PLANT_WEIGHTS,
    closed_loop as closed_loop,
    closed_loop_spectrum as closed_loop_spectrum,
    controller_gain as controller_gain,
    kalman_gain as kalman_gain,
    lambda_max as lambda_max,
    robust_lambda_max as robust_lambda_max,
    suppression_margin as suppression_margin,
    suppression_sweep as suppression_sweep,
)
from .design import (  # noqa: E402
    DesignSpace as DesignSpace,
    DesignWeights as DesignWeights,
    OptimizationResult as OptimizationResult,
    OptimizeSettings as OptimizeSettings,
    SoftPassRate as SoftPassRate,
    closed_loop_objectives as closed_loop_objectives,
    descent_loss as descent_loss,
    design_plant_model as design_plant_model,
    design_space as design_space,
    linear_continuation as linear_continuation,
    optimize_design as optimize_design,
    optimize_gains as optimize_gains,
    optimize_layout as optimize_layout,
    soft_pass_rate as soft_pass_rate,
)
from .refine import (  # noqa: E402
    LayoutMargin as LayoutMargin,
    RefineResult as RefineResult,
    RefineSettings as RefineSettings,
    RestGrowthRefinement as RestGrowthRefinement,
    layout_margin as layout_margin,
    ranked_swaps as ranked_swaps,
    refine_by_rest_growth as refine_by_rest_growth,
    refine_layout as refine_layout,
)
from .element import (  # noqa: E402
    ElementBasis as ElementBasis,
    element_matrices as element_matrices,
    element_strain_energy as element_strain_energy,
)
from .interop import (  # noqa: E402
    node_deflections as node_deflections,
    state_space as state_space,
    state_space_matrices as state_space_matrices,
    write_vtk as write_vtk,
)
from .flutter import (  # noqa: E402
    FlutterBoundary as FlutterBoundary,
    flutter_boundary as flutter_boundary,
    lambda_coalescence as lambda_coalescence,
)
from .sensitivity import coalescence_pressure as coalescence_pressure  # noqa: E402
from .sensitivity import lambda_cr as lambda_cr  # noqa: E402
from .sparse import SparseMatrices as SparseMatrices  # noqa: E402
from .sparse import sparse_matrices as sparse_matrices  # noqa: E402
from .nonlinear import (  # noqa: E402
    ModalStiffness as ModalStiffness,
    condensed_force as condensed_force,
    internal_force as internal_force,
    modal_stiffness as modal_stiffness,
    strain_energy as strain_energy,
    tangent_stiffness as tangent_stiffness,
)
from .laminate import Laminate as Laminate, Ply as Ply  # noqa: E402
from .materials import (  # noqa: E402
    Isotropic as Isotropic,
    Orthotropic as Orthotropic,
    Piezoelectric as Piezoelectric,
    aluminum as aluminum,
    graphite_epoxy as graphite_epoxy,
    material as material,
    mfc as mfc,
    pzt5a as pzt5a,
)
from .modes import (  # noqa: E402
    NaturalModes as NaturalModes,
    aeroelastic_eigenvalues as aeroelastic_eigenvalues,
    aeroelastic_frequencies_squared as aeroelastic_frequencies_squared,
    natural_modes as natural_modes,
)

from .outcome import (  # noqa: E402
    Outcome as Outcome,
    is_failure as is_failure,
    outcome_from_diffrax as outcome_from_diffrax,
    outcome_name as outcome_name,
)
from .piezo import (  # noqa: E402
    PatchLayout as PatchLayout,
    actuator_coupling as actuator_coupling,
    assemble_with_patches as assemble_with_patches,
    layout_from_dict as layout_from_dict,
    layout_to_dict as layout_to_dict,
    patch_layout as patch_layout,
    sensor_coupling as sensor_coupling,
    shuffled_layouts as shuffled_layouts,
)
from .riccati import (  # noqa: E402
    lqr_gain as lqr_gain,
    solve_continuous_are as solve_continuous_are,
    solve_continuous_lyapunov as solve_continuous_lyapunov,
)
from .rom import (  # noqa: E402
    ModalBasis as ModalBasis,
    ReducedModel as ReducedModel,
    aeroelastic_modes as aeroelastic_modes,
    combine_bases as combine_bases,
    critical_pressure as critical_pressure,
    flutters as flutters,
    modal_basis as modal_basis,
    natural_mode_basis as natural_mode_basis,
    parse_basis as parse_basis,
    reduced_model as reduced_model,
    span_basis as span_basis,
)
from .simulate import (  # noqa: E402
    LCOResponse as LCOResponse,
    LCOSettings as LCOSettings,
    Trajectory as Trajectory,
    lco_response as lco_response,
    lco_transient as lco_transient,
    limit_cycle as limit_cycle,
    simulate as simulate,
)
from .sweep import SweepResult as SweepResult, lco_sweep as lco_sweep, load_sweep as load_sweep  # noqa: E402

from . import io as io, studies as studies  # noqa: E402  (the workflows, above the physics)

__version__ = importlib.metadata.version("jaxflutter")
