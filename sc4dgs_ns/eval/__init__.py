"""Image metrics: the offline LPIPS (genuine v0.1 AlexNet weights, no download) that ns-eval reports beside
splatfacto's PSNR and SSIM (torchmetrics), and PSNR / SSIM over the static part of a frame (``masked``)."""
