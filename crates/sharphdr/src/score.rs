//! Fidelity of an HDR result against ground truth (PSNR-mu, SSIM-mu, log2 RMSE).
