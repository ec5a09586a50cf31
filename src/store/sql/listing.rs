// Listing places in pages (included by `store::backends` once per backend).

pub(crate) async fn list_places(p: &P, filter: &PlaceFilter) -> Result<PlacePage, StoreError> {
    let radius = radius_filter(filter)?;
    if filter.limit == 0 {
        return Err(StoreError::Invalid("limit must be at least 1".into()));
    }
    let limit = usize::try_from(filter.limit).unwrap_or(usize::MAX);
    let bbox = radius.map(|(centre, r)| BoundingBox::around(centre, r));
    let sql = BoundingBox::select_sql(filter.traversal.is_some(), bbox.as_ref());
    // One more than a page tells whether another page exists.
    let wanted = limit.saturating_add(1);
    let mut batch = i64::from(filter.limit) + 1;
    if radius.is_some() {
        batch = batch.max(SCAN_BATCH);
    }

    let mut places = Vec::new();
    let mut scanned_to = filter.cursor.unwrap_or(i64::MIN);
    let mut conn = p.reader.acquire().await?;
    'scan: loop {
        let mut query = sqlx::query_as::<_, SummaryRow>(&sql).bind(scanned_to);
        if let Some(traversal) = &filter.traversal {
            query = query.bind(traversal);
        }
        if let Some(bbox) = &bbox {
            query = query.bind(bbox.lat_min).bind(bbox.lat_max);
            if let Some((lo, hi)) = bbox.lon {
                query = query.bind(lo).bind(hi);
            }
        }
        let rows = query.bind(batch).fetch_all(&mut *conn).await?;
        let exhausted = i64::try_from(rows.len()).unwrap_or(i64::MAX) < batch;
        for (id, traversal, key, lat, lon, nodes, edges, updated_at) in rows {
            scanned_to = id;
            if let Some((centre, r)) = radius
                && haversine_m(centre, Location { lat, lon }) > r
            {
                continue;
            }
            places.push(PlaceSummary {
                id,
                traversal,
                key,
                lat,
                lon,
                nodes,
                edges,
                updated_at,
            });
            if places.len() == wanted {
                break 'scan;
            }
        }
        if exhausted {
            break;
        }
    }
    let next_cursor = if places.len() > limit {
        places.truncate(limit);
        places.last().map(|p| p.id)
    } else {
        None
    };
    Ok(PlacePage {
        places,
        next_cursor,
    })
}
