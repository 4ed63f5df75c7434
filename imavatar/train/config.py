"""Training settings. Field docstrings double as the CLI help of `imavatar train`."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from ..errors import ImavatarError, check_choices, check_options, choice
from ..fields.presets import PRESETS
from ..fields.template_prior import PRIOR_SAMPLINGS
from ..fields.template_sdf import SDF_GRADIENTS
from ..methods import METHODS
from ..render.config import TracerConfig
from ..render.renderer import TRACERS

INITS = ("template", "sphere")

# options added after checkpoints were first written, with the values those runs had
LEGACY = {"init": "sphere", "flame_distance_weight": 0.0, "lr_warmup": 0, "deformation_init": "distill",
          "grad_clip": 0.0, "geometry_init": "fit", "template_prior_sampling": "vertex", "template_sdf_smooth": 0,
          "template_sdf_parts": False, "template_sdf_gradient": "cell",
          "template_sdf_face": 0.0, "eikonal_region": "cube", "sdf_residual_on_parts": True,
          "semantic_priors": False, "hair_clearance_weight": 0.0, "fit_bounds": False,
          "rigid_w_weight": 0.0, "mask_weight_beyond": None, "error_sampling": 0.0, "rigid_w_loss": "l2",
          "mask_false_hits": "surface", "mask_alpha": 50.0}
DEFORMATION_INITS = ("prior", "distill")
EIKONAL_REGIONS = ("template", "cube")
GEOMETRY_INITS = ("prior", "fit")
FLAT_TRACING = ("mesh_refresh_every", "mesh_resolution")  # TracerConfig fields that configs held before `tracing`


@dataclass
class TrainConfig:
    method: str = choice("imavatar", METHODS)
    """imavatar, imavatar-unsup (no FLAME loss, the paper's 'Ours-'), a deformation baseline (cnet, fwdskin,
    bmorph, dnet) or nerface (a volume-rendered radiance field)"""
    preset: str = choice("cpu-tex", PRESETS)
    """network sizes: 'cpu-tex' (small, for a laptop CPU, with a hash-grid texture), 'cpu' (the same with the
    MLP texture of Eq. 7's inputs), 'cpu-hash' (cpu with a hash-grid geometry) or 'paper' (the paper's sizes)"""
    resolution: int = 0
    """training images are resized to this many pixels (0 = the dataset's own; rays per step are fixed,
    so a finer image costs little more than loading it)"""
    rays: int = 2048
    """rays per training step (the authors' batch)"""
    error_sampling: float = 0.0
    """share of each step's rays drawn where the avatar is still wrong (a 16x16 map of the rays' errors shared by
    all frames, train/error_tiles.py); the rest are half uniform, half in the face box"""
    edge_rays: float = 0.0
    """share of each step's rays drawn from the frame's own silhouette edge: the pixels within --edge-radius of
    where its mask changes, on both sides, where the avatar's outline is decided (0 = off). 12 and 10 minutes: at 0.2
    builtin:1's IoU 0.944 and whole mask 23.5 dB against 0.934 and 21.2, but the astronaut's IoU 0.896 against
    0.947 (it grows at the shoulders); at 0.1 with --mask-beyond-band 0.03 the astronaut 0.954 and 23.7 dB (both
    its targets), builtin:1 0.955 and 21.2, but builtin:9's whole mask 21.5 against 24.0 dB (its hair's edge pulled
    in) and the demo 29.93 dB / 4.50 deg against 29.69 / 4.44 (docs/design-notes.md 18)"""
    edge_radius: float = 0.02
    """half-width of that edge band, as a share of the image's size (at least one pixel)"""
    lr: float = 5e-4
    """Adam learning rate (the paper uses 1e-4 over days; short CPU runs need more)"""
    lr_warmup: int = 100
    """steps over which the learning rate ramps up linearly: Adam's first steps move every weight by
    the full rate and shift a fitted sdf by several mm at once, which the fast path's mesh seeds
    cannot follow (0 = none)"""
    grad_clip: float = 1.0
    """the gradient's total norm is clipped to this before each step (0 = off). Typical norms are 1-3,
    so each step's gradient is nearly normalised, which Adam's scale invariance leaves harmless; a
    spike (a geometry gradient of norm 38 from near-grazing rays, where the implicit gradient's
    J^-1 is large) then moves the weights no further than any other step, instead of throwing the
    surface off the template for a hundred steps"""
    lr_half_life: int = 3000
    """steps after which the learning rate has halved (exponential decay)"""
    mask_weight: float = 2.0
    """lambda_M of Eq. 14"""
    mask_weight_beyond: float = 10.0
    """with semantic maps: lambda_M for the rays of hair, clothing and other pixels, beyond the template's
    silhouette, which grow from this term. 12-minute runs on a volume subject, 10 on every ray: whole-mask
    PSNR 17.0 against 15.2 dB at 2, silhouette IoU 0.950 against 0.923, but the demo's face lost 0.2 dB and
    0.3 deg; skin and background rays keep --mask-weight (docs/design-notes.md)"""
    mask_beyond_band: float = 0.0
    """with semantic maps: where background rays within this share of the image's size of a hair, clothing or other
    pixel hit the surface, the mask term weighs them --mask-weight-beyond too, as it weighs the misses on hair and
    clothing. At 0.03 (12 and 10 minutes): builtin:1's IoU 0.949 against 0.934, but its whole-mask PSNR 19.1
    against 21.2 dB, and the astronaut's IoU 0.941 against 0.947: the silhouette comes in, so more of the person's
    pixels are missed (docs/design-notes.md 18) (0 = off)"""
    mask_false_hits: str = choice("behind", ("behind", "surface"))
    """the mask term's point on rays that hit the surface where the mask says background: 'behind' (Eq. 12 as the
    paper states it: a non-surface ray's minimum-sdf point, held by w(x_c) = x_d*) the minimum-sdf point behind the
    hit, inside the surface (render/false_hits.py); 'surface' the hit itself, as before: its surface constraints
    hold its sdf at 0, so the term gave a false surface no gradient and nothing pushed it back. With alpha 200
    (12 and 10 minutes): builtin:1's IoU 0.958 against 0.931, whole mask 21.3 against 20.6 dB; the astronaut's
    whole mask 26.6 against 23.4 dB at IoU 0.947 (docs/design-notes.md 20)"""
    mask_gap: float = 0.0
    """with semantic maps: where background rays in the person's concavities hit the surface (pixels that a
    closing of the mask by this share of the image's size fills: the gaps between hair and shoulders, holes),
    the mask term weighs them --mask-weight-beyond, as it weighs the misses on hair and clothing; the outline
    elsewhere keeps the biased balance that lets hair grow (docs/design-notes.md 20) (0 = off)"""
    mask_alpha: float = 200.0
    """occupancy = sigmoid(-alpha * sdf) in the mask loss (IDR's 50 is soft over about +-2.5 px at 128 px). With
    false hits pushed back (--mask-false-hits behind) a sharp occupancy places the edge where the mask has it; at 50
    the soft push of the background beside the surface pulled the hair's edge a pixel in (builtin:1's whole mask
    18.1 against 21.3 dB at 200). Before that fix, 200 let the surface grow past the person (IoU 0.898 against 0.934
    at 50; docs/design-notes.md 18, 20)"""
    mask_alpha_factor: float = 1.0
    """the mask term's alpha is multiplied by this every --mask-alpha-every steps (IDR's schedule: x2 at milestones),
    so the silhouette is placed while the occupancy is soft and sharpened after (1 = alpha fixed). At 2 every 250
    steps (12 and 10 minutes): builtin:1's IoU 0.914 against 0.934, whole mask 21.5 against 21.2 dB; the astronaut's
    IoU 0.876 against 0.947, whole mask 27.2 against 23.4 dB: it grows past the person as at alpha 200
    (docs/design-notes.md 18)"""
    mask_alpha_every: int = 250
    """steps between the mask alpha's milestones"""
    flame_weight: float = 1.0
    """lambda_FL of Eq. 14; 0 disables the FLAME loss (the paper's 'Ours-')"""
    flame_e: float = 1000.0
    """lambda_e of Eq. 13"""
    flame_p: float = 1000.0
    """lambda_p of Eq. 13"""
    flame_w: float = 0.1
    """lambda_w of Eq. 13"""
    flame_max_distance: float = 0.1
    """points farther than this (scaled units) from the template get no FLAME pseudo-GT"""
    volume_w_weight: float = 1.0
    """skinning weights at the random volume points follow the nearest template vertex's
    (keeps W sane off the surface, where wrong weights create ghost correspondences)"""
    flame_distance_weight: float = 100.0
    """weight of the FLAME distance term: squared distance (scaled units) from the traced canonical
    points of hit rays inside the GT mask to the canonical template surface, summed and divided by all
    rays (about half of a batch's rays are such hits) (0 = off). 3-minute runs on a detailed subject:
    test normal error 15.6 deg at 100, 20.7 at 20, 52.8 without the term"""
    flame_distance_decay: float = 0.5
    """the FLAME distance weight is multiplied by this at every milestone, letting detail beyond the
    template emerge"""
    flame_distance_every: int = 2000
    """steps between FLAME distance milestones (halving every 500 steps let the surface drift from
    the template faster than photometric detail grew: 30 deg test normal error after a 10-minute
    demo against 21 deg after 3 minutes)"""
    semantic_priors: bool = True
    """where the data has semantic maps (semantic/<k>.png), the FLAME distance term and the template's E, P, W
    act on skin only; hair is skinned rigidly to the head and clothing to the global joint, at any distance
    from the template (train/pseudo_gt.py class_targets); off: every hit inside the mask is skin"""
    rigid_w_weight: float = 1.0
    """with semantic maps: weight of the error (--rigid-w-loss) of the skinning weights of hair and clothing hits
    against their rigid targets (head, global joint); lambda_w of Eq. 13 (0.1) is too weak to hold them, and hair that
    half follows the torso lags the head when the neck turns beyond the training range (0 = Eq. 13 alone)"""
    rigid_w_loss: str = choice("kl", ("kl", "l2"))
    """how the rigid skinning-weight term measures the error: kl, the target's KL divergence from W, whose
    gradient on the logits of W = softmax(logits + log prior) is W - target wherever W sits, or l2, the squared
    error, whose gradient vanishes where W sits on the wrong joint (weight 10 or 50 moved nothing there). kl at
    weight 1 with hair all on the head, against l2 at 10 keeping the jaw's share, same time: builtin:1 whole mask
    21.2 against 16.7 dB, IoU 0.934 against 0.929; the astronaut whole mask 23.4 against 20.5 dB, IoU 0.947
    against 0.906; the demo (kl at 1) 29.69 dB / 4.44 deg against 29.64 / 4.45. kl at weight 10 grew the hair
    too wide (docs/design-notes.md 17)"""
    hair_clearance_weight: float = 1000.0
    """with semantic maps: weight of the squared shortfall of hair rays' traced canonical points below
    --hair-clearance outside the template, which moves the template's ears and scalp out from under the
    hair (0 = off)"""
    hair_clearance: float = 0.01
    """with semantic maps: the least distance (scaled units; 2.5 mm on a FLAME head) hair lies outside the
    template's skin (thin hair at a hairline lies closer; a larger margin would lift it)"""
    fit_bounds: bool = True
    """grow the tracer's bounding sphere (--bounding-radius, never shrunk) to hold everything the training
    cameras see, so shoulders and long hair in the frame can be learned"""
    init: str = choice("template", INITS)
    """'template': start the canonical sdf and the deformation field from the morphable head
    (--geometry-init and --deformation-init say how); 'sphere': the paper's sphere start"""
    geometry_init: str = choice("prior", GEOMETRY_INITS)
    """template start of the sdf: 'prior' adds the template's signed distance (a grid, blended
    trilinearly) to the learned sdf, whose output starts at zero; 'fit' fits the network alone to
    the template (--init-geometry-steps)"""
    template_sdf_resolution: int = 128
    """grid resolution of the 'prior' sdf start"""
    sdf_residual_scale: float = 1.0
    """'prior' sdf start: the learned sdf residual is scaled by this (below 1: the surface moves
    slower than the texture's geometry features; 0: the template's surface stays as baked and the
    network only gives the texture its features, the reference a learned surface must beat)"""
    sdf_residual_beta: float = 100.0
    """'prior' sdf start: Softplus sharpness of the geometry network, the residual over the template
    (IDR's 100 is nearly a ReLU: the residual's gradient jumps at every unit's kink, a speckle in the
    normals; the sphere start keeps 100)"""
    template_sdf_parts: bool = True
    """'prior' sdf start: the template's small parts (the eyeballs) on finer grids of their own
    (untrained 5.55 against 5.91 deg test normal error on the demo subject; trained, see
    docs/design-notes.md)"""
    sdf_residual_on_parts: bool = False
    """'prior' sdf start (with --template-sdf-parts): the learned residual acts on the small parts too (the
    eyeballs and the lids round them). Off (default) it fades out over their boxes: there the images show
    the gaze, an iris moving over a rigid ball, which a canonical residual cannot hold, and it carved rings
    round the eyes instead (test normal error 4.41 against 5.02 deg on the demo subject; docs/design-notes.md)"""
    template_sdf_smooth: int = 2
    """'prior' sdf start: Loop subdivision levels of the template before the bake, so the start has
    smooth normals rather than the facets' (fields/template_sdf.py)"""
    template_sdf_gradient: str = choice("node", SDF_GRADIENTS)
    """'prior' sdf start: the template sdf's normals are the trilinear blend of its grid's node
    gradients ('node'), or the derivative of the trilinear blend of its values ('cell', which jumps at
    every cell face: untrained 3.36 against 1.74 deg normal error at the plain built-in head's rest
    pose, 3.40 against 2.52 on its test split)"""
    template_sdf_face: float = 0.5
    """'prior' sdf start (with --template-sdf-parts): the inner face (brows, eyes, nose, mouth and the
    mouth's inside) on a grid of its own whose cell is this fraction of the main grid's, replacing the
    main grid there: the lips' contact and the eyelids are thinner than a 128^3 cell (untrained test
    normal error 4.38 against 5.11 deg on the detailed demo subject, 2.26 against 2.52 on the plain
    head; 0 = none; docs/design-notes.md)"""
    init_geometry_steps: int = 600
    """Adam steps of the template fit of the sdf ('fit' only; 3-minute runs: 21.4 dB test face PSNR
    after 600 steps against 19.8 after 200)"""
    deformation_init: str = choice("prior", DEFORMATION_INITS)
    """template start of the deformation field: 'prior' adds the template's E, P, W (a grid of nearest
    template vertices, blended trilinearly) to the learned ones, so the field starts exactly as the
    template deforms and learns the person's difference; 'distill' fits the network alone to them"""
    template_prior_resolution: int = 64
    """grid resolution of the 'prior' deformation start"""
    template_prior_sampling: str = choice("surface", PRIOR_SAMPLINGS)
    """'prior' deformation start: a grid node takes the template's values at its nearest surface
    point ('surface') or nearest vertex ('vertex', whose jumps speckle the deformed normals:
    untrained 3.63 against 4.41 deg test normal error on plain builtin:0 data)"""
    init_deformation_steps: int = 150
    """Adam steps distilling the template's E, P, W into the deformation field ('distill' only)"""
    table_lr_factor: float = 10.0
    """hash-grid geometries: the feature tables learn at this multiple of --lr"""
    shading_lr_factor: float = 25.0
    """shaded textures (the preset's texture shading 'sh'): the 27 light coefficients learn at this
    multiple of --lr (at 1x the light barely moves from its uniform start and the albedo takes the shading)"""
    geometry_lr_factor: float = 1.0
    """the geometry network (not its hash tables, see --table-lr-factor) learns at this multiple of --lr"""
    coarse_to_fine: int = 1000
    """hash-grid geometries from a sphere: steps over which the finer levels open (a template start
    fits every level at once and trains them all from step 0)"""
    eikonal_weight: float = 0.1
    """IDR's eikonal regulariser on random canonical points"""
    eikonal_points: int = 512
    """random canonical points per step for the eikonal term"""
    eikonal_region: str = choice("template", EIKONAL_REGIONS)
    """where the eikonal points are drawn: 'template', inside the template sdf's box when the sdf starts
    from it (else the cube), or 'cube', the tracer's bounding cube (IDR). Beyond the box the template
    sdf is its grid's edge value plus the distance to the box, not a distance function (|grad| up to
    sqrt 2): 87 % of the cube's points lie there and hold nearly all of the start's eikonal loss, which
    the residual network then learned to cancel far from the head"""
    albedo_smoothness_weight: float = 0.0
    """shaded textures: weight of an L1 penalty on the albedo's change between a traced surface point
    and a point jittered around it (intrinsic images' prior: shading varies where the geometry does,
    so what the albedo does not take must come from the normals) (0 = off)"""
    albedo_smoothness_points: int = 256
    """traced surface points per step for the albedo smoothness term"""
    albedo_smoothness_radius: float = 0.01
    """standard deviation (scaled units; 2.5 mm on a FLAME head) of the albedo smoothness jitter"""
    tracer: str = choice("fast", TRACERS)
    """'fast' (mesh-seeded correspondences) or 'dense' (the reference ray marcher); nerface volume-renders"""
    tracing: TracerConfig = field(default_factory=lambda: TracerConfig(mesh_refresh_every=100))
    """the tracers' settings, one flag per field (training refreshes the coarse mesh every 100 steps)"""
    latent_dim: int = 0
    """per-frame latent code length for the geometry (0 = none; nerface always has one, 32 values by default)"""
    refine_pose: bool = False
    """learn per-frame corrections of the tracked pose and camera translation"""
    val_every: int = 250
    """steps between validation renders (RGB | normals | GT PNG)"""
    ckpt_every: int = 250
    """steps between checkpoints"""
    keep_checkpoints: int = 3
    """periodic checkpoint copies kept beside ckpt.pt"""
    seed: int = 0
    """random seed (ray sampling and initialisation)"""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        """A stored config; options it predates take the values that reproduce its run (LEGACY). Flat
        configs, written before the tracer's settings were nested, held FLAT_TRACING beside the others."""
        data = {**LEGACY, **data}
        tracing = data.pop("tracing", None) or {k: data.pop(k) for k in FLAT_TRACING if k in data}
        check_options(cls, data, "training config")
        return cls(**data, tracing=TracerConfig.from_dict({**cls().tracing.to_dict(), **tracing}, "training config"))

    def validate(self) -> None:
        check_choices(self)
        if self.template_sdf_resolution < 2:
            raise ImavatarError(f"--template-sdf-resolution must be >= 2, got {self.template_sdf_resolution}")
        if self.template_prior_resolution < 2:
            raise ImavatarError(f"--template-prior-resolution must be >= 2, got {self.template_prior_resolution}")
        if self.resolution < 0:
            raise ImavatarError(f"--res must be >= 1 (or 0 for the dataset's), got {self.resolution}")
        if not 0 <= self.template_sdf_smooth <= 3:  # each level has 4x the faces: 3 is ~440k on the built-in head
            raise ImavatarError(f"--template-sdf-smooth must be 0-3 Loop levels, got {self.template_sdf_smooth}")
        if not 0 <= self.template_sdf_face <= 1:
            raise ImavatarError(f"--template-sdf-face must be in [0, 1] (the face grid's cell as a fraction of the "
                                f"main grid's; 0 = none), got {self.template_sdf_face}")
        if self.albedo_smoothness_weight < 0:
            raise ImavatarError(f"--albedo-smoothness-weight must be >= 0 (0 = off), got {self.albedo_smoothness_weight}")
        for name in ("init_geometry_steps", "init_deformation_steps", "lr_warmup"):
            if getattr(self, name) < 0:
                raise ImavatarError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if not (self.mask_alpha > 0 and self.mask_alpha_factor >= 1):
            raise ImavatarError(f"--mask-alpha must be > 0 and --mask-alpha-factor >= 1 (1 = fixed), got "
                                f"{self.mask_alpha} and {self.mask_alpha_factor}")
        if self.flame_distance_weight < 0 or not 0 < self.flame_distance_decay <= 1:
            raise ImavatarError(f"--flame-distance-weight must be >= 0 and --flame-distance-decay in (0, 1], got "
                                f"{self.flame_distance_weight} and {self.flame_distance_decay}")
        for name, value in (("rays", self.rays), ("val_every", self.val_every), ("ckpt_every", self.ckpt_every),
                            ("mesh_refresh_every", self.tracing.mesh_refresh_every),
                            ("flame_distance_every", self.flame_distance_every),
                            ("mask_alpha_every", self.mask_alpha_every),
                            ("albedo_smoothness_points", self.albedo_smoothness_points)):
            if value < 1:
                raise ImavatarError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        if self.sdf_residual_scale < 0:
            raise ImavatarError(f"--sdf-residual-scale must be >= 0 (0: the template's surface stays as baked), "
                                f"got {self.sdf_residual_scale}")
        if self.hair_clearance_weight < 0 or self.hair_clearance < 0:
            raise ImavatarError(f"--hair-clearance-weight and --hair-clearance must be >= 0, got "
                                f"{self.hair_clearance_weight} and {self.hair_clearance}")
        if self.grad_clip < 0:
            raise ImavatarError(f"--grad-clip must be >= 0 (0 = off), got {self.grad_clip}")
        if not (0 <= self.mask_beyond_band < 0.5 and 0 <= self.mask_gap < 0.5):
            raise ImavatarError(f"--mask-beyond-band and --mask-gap are shares of the image's size in [0, 0.5), got "
                                f"{self.mask_beyond_band} and {self.mask_gap}")
        if not 0 <= self.error_sampling < 1:
            raise ImavatarError(f"--error-sampling must be in [0, 1) (a share of the rays), got {self.error_sampling}")
        if not (0 <= self.edge_rays and self.error_sampling + self.edge_rays < 1 and 0 < self.edge_radius < 0.5):
            raise ImavatarError(f"--edge-rays must be >= 0 with --error-sampling + --edge-rays < 1, and --edge-radius in "
                                f"(0, 0.5), got {self.edge_rays}, {self.error_sampling} and {self.edge_radius}")
        for name, value in (("table_lr_factor", self.table_lr_factor), ("shading_lr_factor", self.shading_lr_factor),
                            ("geometry_lr_factor", self.geometry_lr_factor),
                            ("sdf_residual_beta", self.sdf_residual_beta),
                            ("albedo_smoothness_radius", self.albedo_smoothness_radius)):
            if not value > 0:
                raise ImavatarError(f"--{name.replace('_', '-')} must be positive, got {value}")
        if not self.lr > 0:
            raise ImavatarError(f"--lr must be positive, got {self.lr}")
