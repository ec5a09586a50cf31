//! `/places`: upsert, read, list, delete.

use std::sync::Arc;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::IntoResponse;

use crate::http::error::Problem;
use crate::http::extract::{Json, Path, Query};
use crate::service::api::{PlaceIn, PlaceListParams, PlaceOut, PlacePageOut};
use crate::service::{Service, ServiceError};
use crate::store::PlaceFilter;

/// Store one place; idempotent on (traversal, key).
#[utoipa::path(post, path = "/places", tag = "places", request_body = PlaceIn,
    responses(
        (status = 201, description = "Inserted", body = PlaceOut),
        (status = 200, description = "Updated or unchanged", body = PlaceOut),
        (status = 400, body = Problem), (status = 413, body = Problem),
        (status = 415, body = Problem), (status = 422, body = Problem),
        (status = 503, body = Problem)))]
pub async fn upsert(
    State(service): State<Arc<Service>>,
    Json(input): Json<PlaceIn>,
) -> Result<impl IntoResponse, ServiceError> {
    let place = service.upsert_place(input).await?;
    let status = if place.outcome.as_deref() == Some("inserted") {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, axum::Json(place)))
}

#[utoipa::path(get, path = "/places/{id}", tag = "places",
    params(("id" = i64, Path, description = "Place id")),
    responses((status = 200, body = PlaceOut), (status = 404, body = Problem)))]
pub async fn get(
    State(service): State<Arc<Service>>,
    Path(id): Path<i64>,
) -> Result<axum::Json<PlaceOut>, ServiceError> {
    Ok(axum::Json(service.get_place(id).await?))
}

#[utoipa::path(delete, path = "/places/{id}", tag = "places",
    params(("id" = i64, Path, description = "Place id")),
    responses((status = 204, description = "Deleted"), (status = 404, body = Problem)))]
pub async fn delete(
    State(service): State<Arc<Service>>,
    Path(id): Path<i64>,
) -> Result<StatusCode, ServiceError> {
    service.delete_place(id).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Places by id, optionally of one traversal or within `radius_m` of `near=lat,lon`.
#[utoipa::path(get, path = "/places", tag = "places", params(PlaceListParams),
    responses((status = 200, body = PlacePageOut), (status = 400, body = Problem),
        (status = 422, body = Problem)))]
pub async fn list(
    State(service): State<Arc<Service>>,
    Query(params): Query<PlaceListParams>,
) -> Result<axum::Json<PlacePageOut>, ServiceError> {
    let max = service.config.limits.max_page;
    let limit = params.limit.unwrap_or(100);
    if limit == 0 || limit > max {
        return Err(ServiceError::Invalid(format!(
            "limit: must be within 1..={max} (limits.max_page), got {limit}"
        )));
    }
    let near = match &params.near {
        None => None,
        Some(text) => {
            let parsed = text.split_once(',').and_then(|(a, b)| {
                Some((a.trim().parse::<f64>().ok()?, b.trim().parse::<f64>().ok()?))
            });
            match parsed {
                Some((lat, lon))
                    if (-90.0..=90.0).contains(&lat) && (-180.0..=180.0).contains(&lon) =>
                {
                    Some((lat, lon))
                }
                _ => {
                    return Err(ServiceError::Invalid(format!(
                        "near: expected lat,lon in degrees, got {text:?}"
                    )));
                }
            }
        }
    };
    match (near.is_some(), params.radius_m) {
        (true, None) => {
            return Err(ServiceError::Invalid("near needs radius_m".into()));
        }
        (false, Some(_)) => {
            return Err(ServiceError::Invalid("radius_m needs near=lat,lon".into()));
        }
        (_, Some(r)) if !(r.is_finite() && r > 0.0) => {
            return Err(ServiceError::Invalid(format!(
                "radius_m: must be positive, got {r}"
            )));
        }
        _ => {}
    }
    let page = service
        .list_places(PlaceFilter {
            traversal: params.traversal,
            near,
            radius_m: params.radius_m,
            limit,
            cursor: params.cursor,
        })
        .await?;
    Ok(axum::Json(page))
}
