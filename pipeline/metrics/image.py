"""Image-space metrics: mask IoU, SSIM and L1, one value per image."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from pipeline.geometry.checks import check_shape


def _check_pair(
    a: torch.Tensor, b: torch.Tensor, spec: str, names: tuple[str, str]
) -> None:
    check_shape(a, spec, names[0])
    if b.shape != a.shape:
        check_shape(b, spec, names[1])
        raise ValueError(
            f"{names[1]}: expected shape {list(a.shape)} (as {names[0]}), "
            f"got {list(b.shape)}"
        )


def mask_iou(
    pred: torch.Tensor, gt: torch.Tensor, threshold: float = 0.5
) -> torch.Tensor:
    """Silhouette IoU per image after binarising both masks with ``> threshold``.

    We use 0.5 on the soft silhouette. ``threshold=0.0`` reproduces the official code
    (``> 0``), which dilates a soft-rasterised prediction by about one pixel. Two
    empty masks give IoU 1 (the official ``|I| / (|U| + 1e-12)`` would give 0).

    Args:
        pred: (N, 1, H, W) float soft or binary predicted silhouettes.
        gt: (N, 1, H, W) float or bool ground-truth masks.
        threshold: a pixel is foreground where its value is strictly greater.

    Returns:
        (N,) float32 IoU.
    """
    _check_pair(pred, gt, "N 1 H W", ("pred", "gt"))
    p = (pred > threshold).flatten(1)
    g = (gt.float() > threshold).flatten(1) if gt.dtype != torch.bool else gt.flatten(1)
    inter = (p & g).sum(dim=1).float()
    union = (p | g).sum(dim=1).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))


def gaussian_window(
    window: int = 11, sigma: float = 1.5, dtype=torch.float32, device=None
):
    """Normalised 1D Gaussian taps ``exp(-x^2 / (2 sigma^2))``, ``x = -(w//2) .. w//2``.

    Args:
        window: odd number of taps.
        sigma: standard deviation in pixels.
        dtype: of the result.
        device: of the result.

    Returns:
        (window,) float, sums to 1.
    """
    x = torch.arange(window, dtype=torch.float64) - window // 2
    g = torch.exp(-(x**2) / (2.0 * sigma**2))
    return (g / g.sum()).to(dtype=dtype, device=device)


def ssim(
    img1: torch.Tensor,
    img2: torch.Tensor,
    window: int = 11,
    sigma: float = 1.5,
    padding: str = "zeros",
    data_range: float = 1.0,
) -> torch.Tensor:
    """Structural similarity (Wang et al. 2004) per image, mean over channels and map.

    Gaussian-weighted local statistics, per channel, ``C1 = (0.01 L)^2`` and
    ``C2 = (0.03 L)^2`` with ``L = data_range``, population (not sample) covariances.

    ``padding="zeros"`` (default) is the official implementation (pytorch-ssim): the
    window is convolved with zero padding ``window // 2``, so the map keeps the image
    size and the dark frame pulls the border values down. ``padding="valid"`` keeps
    only windows inside the image, which is what scikit-image computes by default
    (``structural_similarity(..., gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=1)`` crops ``(window - 1) / 2`` pixels).

    Args:
        img1: (N, C, H, W) float images in [0, data_range].
        img2: (N, C, H, W) float, same shape.
        window: odd window size in pixels (11 = skimage's 2 * int(3.5 sigma + 0.5) + 1).
        sigma: Gaussian standard deviation in pixels.
        padding: "zeros" or "valid".
        data_range: dynamic range L of the images.

    Returns:
        (N,) float SSIM, differentiable.
    """
    _check_pair(img1, img2, "N C H W", ("img1", "img2"))
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window: expected an odd positive size, got {window}")
    if padding not in ("zeros", "valid"):
        raise ValueError(f"padding: expected 'zeros' or 'valid', got {padding!r}")
    if padding == "valid" and min(img1.shape[-2:]) < window:
        raise ValueError(
            f"img1: padding='valid' needs H, W >= window ({window}), "
            f"got {list(img1.shape)}"
        )
    c = img1.shape[1]
    g = gaussian_window(window, sigma, img1.dtype, img1.device)
    kx = g.view(1, 1, 1, window).expand(c, 1, 1, window)
    ky = g.view(1, 1, window, 1).expand(c, 1, window, 1)
    pad = window // 2 if padding == "zeros" else 0

    def blur(
        x: torch.Tensor,
    ) -> torch.Tensor:  # separable Gaussian, grouped per channel
        x = F.conv2d(x, kx, padding=(0, pad), groups=c)
        return F.conv2d(x, ky, padding=(pad, 0), groups=c)

    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mu1, mu2 = blur(img1), blur(img2)
    s11 = blur(img1 * img1) - mu1 * mu1
    s22 = blur(img2 * img2) - mu2 * mu2
    s12 = blur(img1 * img2) - mu1 * mu2
    num = (2 * mu1 * mu2 + c1) * (2 * s12 + c2)
    den = (mu1 * mu1 + mu2 * mu2 + c1) * (s11 + s22 + c2)
    return (num / den).flatten(1).mean(dim=1)


def l1(img1: torch.Tensor, img2: torch.Tensor) -> torch.Tensor:
    """Mean absolute error per image over all channels and pixels (official ``get_L1``).

    Args:
        img1: (N, C, H, W) float.
        img2: (N, C, H, W) float, same shape.

    Returns:
        (N,) float, differentiable.
    """
    _check_pair(img1, img2, "N C H W", ("img1", "img2"))
    return (img1 - img2).abs().flatten(1).mean(dim=1)
